#!/usr/bin/env python3
"""The ratio reference of `cargo bench --bench upsample`: paper B's upsampling network (appendix B
widths: levels (k_max, 0.25, [32,32,64]), (k_max/2, 0.5, [64,64,128]), (k_max/4, 0.6,
[128,128,256]), (k_max/8, 0.7, [256,256,512]), 32 neighbours per group, reduction to 64 per level,
3-NN propagation, r branches of 256, 128, shared 64, 3, tanh) in PyTorch on the CPU, written the
usual dense way: every patch padded to k_max = 1280 rows, padding masked in the ball query.

Same inputs as the Rust bench: 4 patches of 900 real points uniform in the unit ball, r = 8,
float32, 2 threads. Prints the inference time of one batch (grouping included), generated
points per second, and one training step (forward, backward of a sum-of-squares loss, Adam).

    pip install torch numpy
    python3 scripts/bench_upsample_torch.py [--reps 3] [--threads 2]
"""
import argparse
import time

import numpy as np
import torch
import torch.nn as nn

PAD = -2.0


def ball(n, rng):
    out = []
    while len(out) < n:
        p = rng.uniform(-1, 1, size=(n, 3))
        out.extend(p[(p * p).sum(1) <= 1.0])
    return np.array(out[:n], dtype=np.float32)


def fps(pos, valid, m):
    """Farthest-point sampling of m centres per patch among valid points [B, N]."""
    b, n, _ = pos.shape
    dist = torch.full((b, n), float("inf"))
    dist[~valid] = -1.0
    cur = (pos.pow(2).sum(-1) + (~valid) * 1e9).argmin(1)
    idx = torch.empty((b, m), dtype=torch.long)
    ar = torch.arange(b)
    for i in range(m):
        idx[:, i] = cur
        c = pos[ar, cur].unsqueeze(1)
        d = (pos - c).pow(2).sum(-1)
        dist = torch.minimum(dist, torch.where(valid, d, torch.full_like(d, -1.0)))
        cur = dist.argmax(1)
    return idx


def ball_query(pos, valid, centres, radius, k):
    d = torch.cdist(centres, pos).pow(2)
    d = d.masked_fill(~valid.unsqueeze(1), float("inf"))
    dk, ik = d.topk(k, dim=-1, largest=False)
    first = ik[..., :1].expand_as(ik)
    return torch.where(dk <= radius * radius, ik, first)


def gather(x, idx):
    """x [B, N, C], idx [B, M, K] -> [B, M, K, C]."""
    b, m, k = idx.shape
    return x.gather(1, idx.reshape(b, m * k, 1).expand(-1, -1, x.shape[-1])).reshape(b, m, k, -1)


class Net(nn.Module):
    def __init__(self, k_max, r, feats=6):
        super().__init__()
        self.levels = [(1.0, 0.25, [32, 32, 64]), (0.5, 0.5, [64, 64, 128]),
                       (0.25, 0.6, [128, 128, 256]), (0.125, 0.7, [256, 256, 512])]
        self.k_max, self.r = k_max, r
        self.mlps = nn.ModuleList()
        self.reduce = nn.ModuleList()
        c = feats
        for _, _, widths in self.levels:
            layers, n_in = [], 3 + c
            for w in widths:
                layers += [nn.Linear(n_in, w), nn.Tanh()]
                n_in = w
            self.mlps.append(nn.Sequential(*layers))
            self.reduce.append(nn.Sequential(nn.Linear(n_in, 64), nn.Tanh()))
            c = n_in
        self.b1 = nn.Parameter(torch.randn(r, 256, 256) * 0.05)
        self.b1b = nn.Parameter(torch.zeros(r, 256))
        self.b2 = nn.Parameter(torch.randn(r, 256, 128) * 0.05)
        self.b2b = nn.Parameter(torch.zeros(r, 128))
        self.head = nn.Sequential(nn.Linear(128, 64), nn.Tanh(), nn.Linear(64, 3), nn.Tanh())

    def plan(self, x):
        pos = x[..., :3]
        valid = (pos != PAD).any(-1)
        plans, p, v = [], pos, valid
        for li, (g, radius, _) in enumerate(self.levels):
            m = int(self.k_max * g)
            cidx = torch.arange(p.shape[1]).expand(p.shape[0], -1) if li == 0 else fps(p, v, m)
            cpos = p.gather(1, cidx.unsqueeze(-1).expand(-1, -1, 3))
            cval = v.gather(1, cidx)
            grp = ball_query(p, v, cpos, radius, 32)
            if li > 0:
                d = torch.cdist(pos, cpos).masked_fill(~cval.unsqueeze(1), float("inf"))
                dk, ik = d.topk(3, dim=-1, largest=False)
                w = 1.0 / (dk + 1e-8)
                w = w / w.sum(-1, keepdim=True)
            else:
                ik = w = None
            plans.append((cpos, grp, ik, w))
            p, v = cpos, cval
        return plans, valid

    def forward(self, x, plans):
        pos = x[..., :3]
        p, f = pos, x
        ups = []
        for li, (cpos, grp, ik, w) in enumerate(plans):
            g = torch.cat([gather(p, grp) - cpos.unsqueeze(2), gather(f, grp)], -1)
            feat = self.mlps[li](g).max(2).values
            red = self.reduce[li](feat)
            ups.append(red if ik is None else (gather(red, ik) * w.unsqueeze(-1)).sum(2))
            p, f = cpos, feat
        lat = torch.cat(ups, -1)  # [B, N, 256]
        h = torch.tanh(torch.einsum("bnc,rcd->bnrd", lat, self.b1) + self.b1b)
        h = torch.tanh(torch.einsum("bnrc,rcd->bnrd", h, self.b2) + self.b2b)
        o = self.head(h)  # [B, N, r, 3]
        return o + pos.unsqueeze(2)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    k_max, r, k, b = 1280, 8, 900, 4
    rng = np.random.default_rng(1)
    x = np.full((b, k_max, 6), PAD, dtype=np.float32)
    for i in range(b):
        x[i, :k, :3] = ball(k, rng)
        x[i, :k, 3] = 0.01
        x[i, :k, 4:] = 0.0
    x = torch.from_numpy(x)
    net = Net(k_max, r)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    best_inf, best_plan, best_step = float("inf"), float("inf"), float("inf")
    for _ in range(a.reps):
        with torch.no_grad():
            t = time.perf_counter()
            plans, valid = net.plan(x)
            tp = time.perf_counter() - t
            y = net(x, plans)
            ti = time.perf_counter() - t
        best_inf, best_plan = min(best_inf, ti), min(best_plan, tp)
        t = time.perf_counter()
        plans, valid = net.plan(x)
        y = net(x, plans)
        loss = (y[valid] ** 2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        best_step = min(best_step, time.perf_counter() - t)
    pts = b * k * r
    print(f"| PyTorch {torch.__version__} inference, batch {b} (grouping + network) | {best_inf:.3f} s | {pts / best_inf:.0f} points/s |")
    print(f"|   of which grouping (ball query, FPS, 3-NN) | {best_plan:.3f} s | |")
    print(f"| PyTorch training step, batch {b} (forward, backward, Adam) | {best_step:.3f} s | |")


if __name__ == "__main__":
    main()

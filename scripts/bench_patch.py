#!/usr/bin/env python3
"""pc-patch on a ~500k-particle 3D dam-break frame, against a numpy/scipy version of the same
steps measured in the same run. Prints Markdown tables for BENCHMARKS.md.

    python3 scripts/bench_patch.py [--bin target/release] [--keep DIR]

decompose: surface detection (mean neighbour offset within 2 spacings), band centres
(Poisson-disk, stride R = 3 spacings), fill centres for uncovered points, member lists and
owners, one frame. The reference does the same with scipy.spatial.cKDTree (ball queries and
nearest-neighbour queries on 2 workers) and a Python dart-throwing loop over a cell hash.

pairs: the paper's 3D setting (r = 8, k_max 1280, n_max 10240, R = 3 low-res spacings) with a
synthetic low-res cloud, 512 centres. The reference extracts the same number of patches from
the same frames with cKDTree ball queries (input and target, three frames, padding to k_max /
n_max); it skips the down-sampling, so it is a lower bound on the time a scipy pipeline needs.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.spatial import cKDTree


def run(cmd):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out.stdout


def ref_decompose(pos, s):
    t = time.perf_counter()
    h, radius = 2 * s, 3 * s
    tree = cKDTree(pos)
    nbrs = tree.query_ball_point(pos, h, workers=2)
    off = np.array([np.linalg.norm((pos[n].mean(0) - p)) if len(n) > 1 else h for n, p in zip(nbrs, pos)])
    count = np.array([len(n) - 1 for n in nbrs])
    surf = (off > 0.2 * h) | (count < 4 / 3 * np.pi * 8 / 3)
    stree = cKDTree(pos[surf])
    dist, _ = stree.query(pos, distance_upper_bound=2 * s, workers=2)
    rng = np.random.default_rng(0)
    band = np.flatnonzero(dist <= s)
    rng.shuffle(band)
    cells = {}
    chosen = []
    for i in band:
        k = tuple((pos[i] // radius).astype(int))
        ok = True
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    for j in cells.get((k[0] + dx, k[1] + dy, k[2] + dz), ()):
                        if np.sum((pos[i] - pos[j]) ** 2) < radius * radius:
                            ok = False
                            break
        if ok:
            cells.setdefault(k, []).append(i)
            chosen.append(i)
    ctree = cKDTree(pos[chosen])
    d, _ = ctree.query(pos, distance_upper_bound=radius, workers=2)
    uncovered = np.flatnonzero(~np.isfinite(d))
    fill = []
    for i in uncovered:  # the same dart throwing, radius R
        k = tuple((pos[i] // radius).astype(int))
        if all(np.sum((pos[i] - pos[j]) ** 2) >= radius * radius
               for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
               for j in cells.get((k[0] + dx, k[1] + dy, k[2] + dz), ())):
            cells.setdefault(k, []).append(i)
            fill.append(i)
    centres = pos[chosen + fill]
    members = tree.query_ball_point(centres, radius, workers=2)
    owner = cKDTree(centres).query(pos, workers=2)[1]
    return time.perf_counter() - t, len(centres), sum(len(m) for m in members), owner


def ref_pairs(frames_hi, ids_lo, centres, radius, k_max, n_max):
    t = time.perf_counter()
    lo = [f[ids_lo] for f in frames_hi]
    trees_lo = [cKDTree(f) for f in lo]
    trees_hi = [cKDTree(f) for f in frames_hi]
    x = np.full((len(centres), 3, k_max, 6), -2.0, np.float32)
    y = np.full((len(centres), 3, n_max, 3), -2.0, np.float32)
    for b, c in enumerate(centres):
        for f in range(3):
            cf = lo[f][c]
            li = trees_lo[f].query_ball_point(cf, radius)[:k_max]
            hi = trees_hi[f].query_ball_point(cf, radius)[:n_max]
            x[b, f, : len(li), :3] = (lo[f][li] - cf) / radius
            y[b, f, : len(hi)] = (frames_hi[f][hi] - cf) / radius
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"), "release"))
    ap.add_argument("--keep", help="directory for the simulated frames (reused when present)")
    a = ap.parse_args()
    work = a.keep or tempfile.mkdtemp()
    seq = os.path.join(work, "big3d")
    if not os.path.exists(os.path.join(seq, "frame_00002.npz")):
        run([f"{a.bin}/sph-sim", "--scene", "dam-break-3d", "--spacing", "0.0009", "--duration", "0.002",
             "--fps", "1000", "-o", seq, "--quiet"])
    s = json.load(open(os.path.join(seq, "meta.json")))["spacing"]
    frames = [np.load(os.path.join(seq, f"frame_{k:05d}.npz"))["pos"] for k in range(3)]
    n = len(frames[0])
    cores = os.cpu_count()

    t = time.perf_counter()
    d = json.loads(run([f"{a.bin}/pc-patch", "decompose", seq, "-o", os.path.join(work, "patches"),
                        "--frames", "0:1", "--json", "-q", "--threads", "2"]))
    ours = time.perf_counter() - t
    ref_t, ref_p, ref_m, _ = ref_decompose(frames[0], s)
    print(f"pc-patch decompose, one 3D frame of {n} particles, {cores} cores")
    print()
    print("| | seconds (wall, with file I/O) | patches | ratio ours / reference | goal |")
    print("|---|---|---|---|---|")
    print(f"| pc-patch decompose | {ours:.2f} | {d['mean_patches']:.0f} | {ours / ref_t:.3f} | < 2 s |")
    print(f"| numpy/scipy reference (cKDTree, 2 workers) | {ref_t:.2f} | {ref_p} | 1 | |")
    print()

    t = time.perf_counter()
    p = json.loads(run([f"{a.bin}/pc-patch", "pairs", seq, "-o", os.path.join(work, "pairs.npz"),
                        "--factor", "8", "--k-max", "1280", "--n-max", "10240", "--patches-per-frame", "512",
                        "--json", "-q", "--threads", "2"]))
    ours = time.perf_counter() - t
    ids = np.load(os.path.join(seq, "frame_00000.npz"))["id"]
    sub = np.random.default_rng(0).choice(n, n // 8, replace=False)
    centres = np.random.default_rng(1).choice(len(sub), p["patches"], replace=False)
    ref_t = ref_pairs(frames, sub, centres, p["radius"], 1280, 10240)
    print(f"pc-patch pairs, paper B's 3D setting (r = 8, k_max 1280, n_max 10240), {n} high-res particles")
    print()
    print("| | seconds (wall) | patches | patches/s | ratio ours / reference (time per patch) |")
    print("|---|---|---|---|---|")
    print(f"| pc-patch pairs (incl. down-sampling, smoothing, surface band, write) | {ours:.2f} | {p['patches']} | {p['patches'] / ours:.0f} | {(ours / p['patches']) / (ref_t / len(centres)):.3f} |")
    ex = p["extract_seconds"]
    print(f"| of which centres + extraction | {ex:.2f} | {p['patches']} | {p['patches'] / ex:.0f} | {(ex / p['patches']) / (ref_t / len(centres)):.3f} |")
    print(f"| numpy/scipy reference (patch extraction only, random centres) | {ref_t:.2f} | {len(centres)} | {len(centres) / ref_t:.0f} | 1 |")
    print(f"(mean k {p['mean_k']:.0f}, mean n {p['mean_n']:.0f}, point ratio {p['point_ratio']:.2f}; ids sorted: {bool(np.all(ids == np.arange(n)))})")


if __name__ == "__main__":
    sys.exit(main())

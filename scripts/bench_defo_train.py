#!/usr/bin/env python3
"""defo-train generate for one 40^4 SDF (paper A's drop setting: 3 aligned 20^4 deformations, a
10^4 refinement field) and the model's size on disk. Prints a Markdown table for BENCHMARKS.md.

    python3 scripts/bench_defo_train.py [--bin target/release]

--size stairs makes the data at `make paper-a-stairs`' size instead: 67 x 43 x 43 x 50 SDFs (6.2M
nodes, the paper's 50^4), 25^4 deformations and a 15^4 refinement field.

BENCH_DIR=DIR keeps the synthetic data and the model in DIR (default: a fresh temporary
directory), for profiling `defo-train generate` on them afterwards.

The data are synthetic (a moving 4D drop and smooth deformation fields): the figure is the cost
of inference, which does not depend on what the networks learned. The model is trained for a
few steps only so that it exists.
"""
import argparse
import json
import os
import re
import subprocess
import tempfile
import time

import numpy as np


def grid(path, values, h, alpha=None):
    arrays = dict(values=values.astype(np.float32), origin=np.zeros(4), spacing=np.full(4, h))
    if alpha is not None:
        arrays["alpha"] = np.asarray(alpha, float)
    np.savez(path, **arrays)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"), "release"))
    ap.add_argument("--size", choices=["drop", "stairs"], default="drop")
    a = ap.parse_args()
    d = os.environ.get("BENCH_DIR") or tempfile.mkdtemp()
    # nodes along x, y, z, t; deformation and refinement nodes per axis
    dims, m, res = ((40, 40, 40, 40), 20, 10) if a.size == "drop" else ((67, 43, 43, 50), 25, 15)
    h = 1 / (dims[0] - 1)
    t, z, y, xx = np.meshgrid(*[np.arange(k) * h for k in reversed(dims)], indexing="ij")
    os.makedirs(f"{d}/data")
    rng = np.random.default_rng(0)
    for k in range(6):
        al = rng.uniform(0, 1, 3)
        cx, cy, r = 0.3 + 0.4 * al[0], 0.3 + 0.4 * al[1], 0.1 + 0.05 * al[2]
        phi = np.sqrt((xx - cx) ** 2 + (y - 0.7 + 0.4 * t) ** 2 + (z - cy) ** 2) - r
        grid(f"{d}/data/s{k}.npz", phi, h, al)
    os.makedirs(f"{d}/aligned")
    # m nodes per axis spanning the SDFs' box
    T, Z, Y, X = np.meshgrid(*[np.linspace(0, (k - 1) * h, m) for k in reversed(dims)], indexing="ij")
    hm = [(k - 1) * h / (m - 1) for k in dims]
    for i in range(3):
        u = np.stack([0.05 * np.sin(3 * X + i), 0.05 * np.cos(2 * Y), 0.02 * np.sin(Z * T), 0.01 * X], -1)
        np.savez(f"{d}/aligned/ustar_{i + 1}.npz", values=u.astype(np.float32), origin=np.zeros(4),
                 spacing=np.array(hm))
    json.dump({"kind": "aligned", "files": [f"ustar_{i + 1}.npz" for i in range(3)], "targets": []},
              open(f"{d}/aligned/deformations.json", "w"))
    subprocess.run([f"{a.bin}/defo-train", "fit", f"{d}/data", "--psi0", f"{d}/data/s0.npz", "--aligned",
                    f"{d}/aligned", "-o", f"{d}/model", "--steps-param", "2", "--steps-defo", "2",
                    "--defo-res", str(res), "--val-fraction", "0", "-q"], check=True)
    times = []
    for k in range(5):
        out = subprocess.run([f"{a.bin}/defo-train", "generate", "--model", f"{d}/model", "--alpha",
                              "0.3,0.6,0.5", "-o", f"{d}/gen.npz"], check=True, capture_output=True, text=True)
        times.append(float(re.search(r"([0-9.]+) ms each", out.stderr).group(1)))
    # a loaded model generating many SDFs (the batch form): the per-SDF cost once warm
    with open(f"{d}/alphas.txt", "w") as f:
        for k in range(12):
            f.write(f"{(k % 4) / 3:.3f},{(k % 3) / 2:.3f},0.5\n")
    out = subprocess.run([f"{a.bin}/defo-train", "generate", "--model", f"{d}/model", "--alphas",
                          f"{d}/alphas.txt", "-o", f"{d}/gen"], check=True, capture_output=True, text=True)
    batch_ms = float(re.search(r"([0-9.]+) ms each", out.stderr).group(1))
    wall = []
    for k in range(3):
        t0 = time.perf_counter()
        subprocess.run([f"{a.bin}/defo-train", "generate", "--model", f"{d}/model", "--alpha", "0.3,0.6,0.5",
                        "-o", f"{d}/gen.npz", "-q"], check=True)
        wall.append(time.perf_counter() - t0)
    size = sum(os.path.getsize(os.path.join(f"{d}/model", f)) for f in os.listdir(f"{d}/model"))
    weights = os.path.getsize(f"{d}/model/model.safetensors")
    shape = " x ".join(map(str, dims))
    print(f"defo-train generate, {shape} SDF, 3 aligned {m}^4 deformations, {res}^4 refinement, {os.cpu_count()} cores")
    print()
    print("| | value | goal / paper |")
    print("|---|---|---|")
    print(f"| generate: networks + deformation assembly + advection + refinement (one SDF per process, median of 5) | {sorted(times)[2]:.1f} ms | < 25 ms (paper's phone: 69 + 21.5 ms) |")
    print(f"| the same per SDF, 12 SDFs from one loaded model (--alphas) | {batch_ms:.1f} ms | |")
    print(f"| the whole command (reading the model, writing the SDF) | {1e3 * min(wall):.0f} ms | |")
    print(f"| model directory (weights, psi0, deformations, model.json) | {size / 1e6:.1f} MB | < 30 MB |")
    print(f"| of which network weights | {weights / 1e6:.2f} MB | |")


if __name__ == "__main__":
    main()

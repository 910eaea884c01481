#!/usr/bin/env python3
"""What the steady filter costs in fidelity to the network (BENCHMARKS "Seamless and steady,
round 2"): for upsampled runs of one input, each output point's distance to the network's own
answer for it (the same input run with `--steady 0`, matched by index: both write source j's
outputs in the same slots), in output spacings, and the "strays", outputs more than 1.5 input
spacings from every input point (outside the liquid).

    scripts/steady_fidelity.py INPUT RAW RUN [RUN ...] [--frames 30,60,120]

INPUT the low-res sequence, RAW `pc-upsample run INPUT --steady 0`, each RUN the same input with
other settings. Needs numpy and scipy.
"""
import glob
import json
import os
import sys

import numpy as np
from scipy.spatial import cKDTree


def main():
    args = sys.argv[1:]
    frames = [30, 60, 120]
    if "--frames" in args:
        i = args.index("--frames")
        frames = [int(v) for v in args[i + 1].split(",")]
        del args[i:i + 2]
    if len(args) < 3:
        sys.exit(__doc__)
    lo, raw, runs = args[0], args[1], args[2:]
    s_in = json.load(open(os.path.join(lo, "meta.json")))["spacing"]
    h = json.load(open(os.path.join(raw, "meta.json")))["spacing"]
    for run in [raw] + runs:
        lags = []
        for f in sorted(glob.glob(os.path.join(run, "frame_*.npz"))):
            a = np.load(f)["pos"]
            b = np.load(os.path.join(raw, os.path.basename(f)))["pos"]
            if a.shape != b.shape:
                sys.exit(f"steady_fidelity.py: {f}: {a.shape} points, the raw run has {b.shape}")
            lags.append(np.linalg.norm(a - b, axis=1) / h)
        lag = np.concatenate(lags)
        strays = []
        for t in frames:
            f = os.path.join(run, f"frame_{t:05d}.npz")
            if not os.path.exists(f):
                continue
            y = np.load(f)["pos"]
            x = np.load(os.path.join(lo, f"frame_{t:05d}.npz"))["pos"]
            d = cKDTree(x).query(y)[0] / s_in
            strays.append(f"{(d > 1.5).mean() * 100:.3f}%")
        print(f"{run}: lag median {np.median(lag):.3f} p99 {np.percentile(lag, 99):.2f} "
              f"max {lag.max():.2f}; strays at frames {','.join(map(str, frames))}: {' '.join(strays)}")


if __name__ == "__main__":
    main()

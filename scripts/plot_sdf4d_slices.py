#!/usr/bin/env python3
"""Zero contours of 4D space-time SDFs (values [t, z, y, x]) on one vertical slice z = KZ, at a few
time nodes: a reference, a generated grid and optionally psi0, one panel per time node.

    python3 scripts/plot_sdf4d_slices.py REF.npz GEN.npz --psi0 PSI0.npz --kz 24 -o out.png
        [--times 4,8,12,16,24,36]

Needs numpy and matplotlib. For a quick look without ParaView (ParaView opens the same grids with
`--vtk`).
"""
import argparse
import sys

import numpy as np


def load(path):
    try:
        v = np.load(path)["values"]
    except (OSError, KeyError, ValueError) as e:
        sys.exit(f"plot_sdf4d_slices: {path}: {e}")
    if v.ndim != 4:
        sys.exit(f"plot_sdf4d_slices: {path}: a 4D grid is needed, 'values' has shape {v.shape}")
    return v


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("reference")
    ap.add_argument("generated")
    ap.add_argument("--psi0")
    ap.add_argument("--kz", type=int, required=True, help="index of the slice along z")
    ap.add_argument("--times", default="4,8,12,16,24,36")
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grids = [(load(a.reference), "k", "reference"), (load(a.generated), "r", "generated")]
    if a.psi0:
        grids.insert(0, (load(a.psi0), "gray", "psi0"))
    shape = grids[-1][0].shape
    if any(g.shape != shape for g, _, _ in grids):
        sys.exit("plot_sdf4d_slices: the grids differ in shape")
    ts = [int(t) for t in a.times.split(",")]
    if not 0 <= a.kz < shape[1] or any(not 0 <= t < shape[0] for t in ts):
        sys.exit(f"plot_sdf4d_slices: --kz or --times outside the grid of shape {shape}")
    fig, ax = plt.subplots(1, len(ts), figsize=(3 * len(ts), 3.2), squeeze=False)
    for p, t in zip(ax[0], ts):
        for g, c, _ in grids:
            if g[t, a.kz].min() < 0 < g[t, a.kz].max():
                p.contour(g[t, a.kz], levels=[0], colors=c)
        p.set_title(f"time node {t}")
        # the whole slice, so that panels without liquid keep the others' frame
        p.set_xlim(0, shape[3] - 1)
        p.set_ylim(0, shape[2] - 1)
        p.set_aspect("equal")
        p.set_xticks([])
        p.set_yticks([])
    for _, c, label in grids:
        ax[0][0].plot([], [], color=c, label=label)
    ax[0][0].legend(fontsize=7, loc="upper left")
    plt.tight_layout()
    plt.savefig(a.output, dpi=80)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""A PySPH output directory (or file list) as a liquid-dl sequence directory.

    python3 scripts/pysph_to_sequence.py PYSPH_OUTPUT_DIR -o SEQ [--array fluid] [--fps F]

PySPH dumps every --pfreq iterations, at uneven times (its time step adapts). A sequence's
frames are evenly spaced, so frame k is placed at t = k / F (F: --fps, default one frame per
median dump interval) with positions, velocities, density and pressure interpolated linearly
between the two dumps around it (particles are matched by PySPH's gid where it is unique, as in
parallel runs, else by their order, which serial PySPH keeps). Writes frame_%05d.npz (pos, vel,
rho, p, id) and a meta.json with dim, dt_frame and spacing (--spacing, or the median distance of
a particle to its nearest neighbour in the first dump); the domain is left to the readers (the
particles' bounds). Needs pysph (pip install pysph) and numpy.
"""
import argparse
import json
import os
import sys

import numpy as np


def fail(msg):
    print(f"pysph_to_sequence: error: {msg}", file=sys.stderr)
    sys.exit(1)


def nearest_spacing(pos):
    """The median nearest-neighbour distance (of at most 2,000 sampled particles)."""
    rng = np.random.default_rng(0)
    sample = pos[rng.choice(len(pos), min(len(pos), 2000), replace=False)]
    best = np.full(len(sample), np.inf)
    for start in range(0, len(pos), 4096):
        d2 = ((sample[:, None, :] - pos[None, start:start + 4096, :]) ** 2).sum(-1)
        d2[d2 == 0] = np.inf
        best = np.minimum(best, d2.min(1))
    return float(np.sqrt(np.median(best)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("inputs", nargs="+", help="a PySPH output directory, or its .npz/.hdf5 files")
    ap.add_argument("-o", "--output", required=True, help="the sequence directory to write")
    ap.add_argument("--array", default="fluid", help="the particle array to convert (default fluid)")
    ap.add_argument("--fps", type=float, help="frames per second of the sequence")
    ap.add_argument("--spacing", type=float, help="the particle spacing (default: from the first dump)")
    a = ap.parse_args()
    try:
        from pysph.solver.utils import get_files, load
    except ImportError:
        fail("pysph is not installed (pip install pysph)")
    files = []
    for i in a.inputs:
        files += get_files(i) if os.path.isdir(i) else [i]
    if len(files) < 2:
        fail(f"{a.inputs[0]}: fewer than two PySPH output files")
    dumps = []
    for f in files:
        d = load(f)
        if a.array not in d["arrays"]:
            fail(f"{f}: no particle array '{a.array}' (has {sorted(d['arrays'])})")
        pa = d["arrays"][a.array]
        x, y, z, u, v, w, rho, p, m, gid = pa.get("x", "y", "z", "u", "v", "w", "rho", "p", "m", "gid")
        gid = gid.astype(np.int64)
        if len(np.unique(gid)) != len(gid):  # serial runs: gid unset, the order is kept
            gid = np.arange(len(gid), dtype=np.int64)
        order = np.argsort(gid, kind="stable")
        cols = [c[order].astype(np.float64) for c in (x, y, z, u, v, w, rho, p, m)]
        dumps.append((float(d["solver_data"]["t"]), gid[order], cols))
    dumps.sort(key=lambda t: t[0])
    times = np.array([t for t, _, _ in dumps])
    if np.any(np.diff(times) <= 0):
        fail("two PySPH dumps have the same time")
    gid0 = dumps[0][1]
    for (t, g, _), f in zip(dumps, files):
        if len(g) != len(gid0) or np.any(g != gid0):
            fail(f"the particles of the dump at t = {t} differ from the first dump's (added or removed particles)")
    dim = 3 if any(np.any(c[2] != 0) or np.any(c[5] != 0) for _, _, c in dumps) else 2
    spacing = a.spacing or nearest_spacing(np.stack(dumps[0][2][0:dim], 1))
    fps = a.fps or 1.0 / float(np.median(np.diff(times)))
    dt = 1.0 / fps
    n_frames = int(np.floor((times[-1] - times[0]) / dt + 1e-9)) + 1
    tmp = a.output + f".{os.getpid()}.partial"
    os.makedirs(tmp)
    for k in range(n_frames):
        t = times[0] + k * dt
        j = min(max(int(np.searchsorted(times, t, side="right")) - 1, 0), len(times) - 2)
        s = (t - times[j]) / (times[j + 1] - times[j])
        c = [(1 - s) * c0 + s * c1 for c0, c1 in zip(dumps[j][2], dumps[j + 1][2])]
        pos = np.stack(c[0:dim], 1).astype(np.float32)
        vel = np.stack(c[3:3 + dim], 1).astype(np.float32)
        np.savez(os.path.join(tmp, f"frame_{k:05d}.npz"), pos=pos, vel=vel,
                 rho=c[6].astype(np.float32), p=c[7].astype(np.float32), id=gid0)
    meta = {"tool": "pysph_to_sequence.py", "dim": dim, "dt_frame": dt, "spacing": spacing,
            "scene": {"pysph_files": files, "array": a.array, "dump_times": times.tolist()}}
    with open(os.path.join(tmp, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
    if os.path.exists(a.output):
        fail(f"{a.output}: exists (choose a new output directory)")
    os.rename(tmp, a.output)
    print(f"pysph_to_sequence: {n_frames} frames of {len(gid0)} particles ({dim}D, spacing {spacing:.4g}, "
          f"{fps:.4g} fps) -> {a.output}", file=sys.stderr)


if __name__ == "__main__":
    main()

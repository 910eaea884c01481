#!/usr/bin/env python3
"""Reference upsamplings for reading paper B's Table 2 terms against a simulation (issue 22.8):
what the nearest-sample measure gives for outputs that are temporally perfect by construction.

    scripts/table2_bounds.py pattern LOWRES OUT SCALE SPACING
        every low-res point replaced by the 8 corners of a cube of half-edge SCALE * SPACING
        around it, moving rigidly with it (SCALE 0.5: the regular output lattice of r = 8)
    scripts/table2_bounds.py smooth UPSAMPLED LOWRES OUT LAMBDA
        pc-upsample's output with each point's offset from its source point smoothed over
        frames, o_t = (1 - LAMBDA) o_(t-1) + LAMBDA o_t (a point is its source's id and its
        rank among the source's outputs)

OUT is a sequence directory (frame_*.npz with pos, vel, source; meta.json copied) for
`eval-metrics surface OUT TRUTH` and scripts/table2.py. Points are clamped half a spacing
inside the tank, as pc-upsample projects them.
"""
import glob
import json
import os
import sys

import numpy as np


def frames(d):
    return sorted(glob.glob(os.path.join(d, "frame_*.npz")))


def pattern(lo_dir, out, scale, spacing):
    m = json.load(open(os.path.join(lo_dir, "meta.json")))
    m["spacing"] = spacing
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    off = corners * scale * spacing
    lo = np.array(m["domain_min"]) + spacing / 2
    hi = np.array(m["domain_max"]) - spacing / 2
    for f in frames(lo_dir):
        z = np.load(f)
        p = np.clip((z["pos"][:, None, :] + off[None]).reshape(-1, 3), lo, hi)
        np.savez(os.path.join(out, os.path.basename(f)), pos=p.astype(np.float32),
                 vel=np.repeat(z["vel"], 8, 0).astype(np.float32),
                 source=np.repeat(np.arange(len(z["pos"])), 8))
    return m


def smooth(up, lo_dir, out, lam):
    prev = {}
    for f in frames(up):
        z = np.load(f)
        lo = np.load(os.path.join(lo_dir, os.path.basename(f)))
        src = z["source"]
        order = np.argsort(src, kind="stable")
        first = np.r_[0, np.flatnonzero(np.diff(src[order])) + 1]
        rank = np.empty(len(src), int)
        rank[order] = np.arange(len(src)) - np.repeat(first, np.diff(np.r_[first, len(src)]))
        off = z["pos"].astype(np.float64) - lo["pos"][src]
        cur = {}
        for i, key in enumerate(zip(lo["id"][src].tolist(), rank.tolist())):
            o = off[i] if key not in prev else (1 - lam) * prev[key] + lam * off[i]
            cur[key] = o
            off[i] = o
        prev = cur
        np.savez(os.path.join(out, os.path.basename(f)),
                 pos=(lo["pos"][src] + off).astype(np.float32), vel=z["vel"], source=src)
    return json.load(open(os.path.join(up, "meta.json")))


def main():
    a = sys.argv[1:]
    if len(a) == 5 and a[0] == "pattern":
        os.makedirs(a[2], exist_ok=True)
        m = pattern(a[1], a[2], float(a[3]), float(a[4]))
        out = a[2]
    elif len(a) == 5 and a[0] == "smooth":
        os.makedirs(a[3], exist_ok=True)
        m = smooth(a[1], a[2], a[3], float(a[4]))
        out = a[3]
    else:
        sys.exit(__doc__)
    json.dump(m, open(os.path.join(out, "meta.json"), "w"))


if __name__ == "__main__":
    main()

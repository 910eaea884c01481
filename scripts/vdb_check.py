#!/usr/bin/env python3
"""Read an OpenVDB file with OpenVDB's own reader (Debian's python3-openvdb: pyopenvdb) and
compare it with the grid .npz it was written from.

    vdb_check.py FILE.vdb GRID.npz [N [T]]   # N random voxels (default 1000); T: time node of a 4D .npz
    vdb_check.py FILE.vdb -                  # the grid's name, class, background, active voxels only

Prints one JSON line: the grid's name, class, background, voxel size, the index-to-world map at
two voxels against the .npz's origin + spacing·ijk, the number of active voxels against the
band |φ| < background, and how many of the N voxels differ from the .npz (value, or active flag:
active exactly where |φ| < background, inactive ones ±background with φ's sign).
Exit status 3 when pyopenvdb is missing.
"""
import json
import sys

try:
    import pyopenvdb as vdb
except ImportError:
    print("vdb_check.py: no pyopenvdb (Debian: apt-get install python3-openvdb)", file=sys.stderr)
    sys.exit(3)
import numpy as np


def main():
    path, npz = sys.argv[1], sys.argv[2]
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 1000
    t = int(sys.argv[4]) if len(sys.argv) > 4 else None
    grids, _ = vdb.readAll(path)
    g = grids[0]
    if npz == "-":
        print(json.dumps({"grids": len(grids), "name": g.name, "class": str(g.gridClass),
                          "background": g.background, "active": g.activeVoxelCount(),
                          "voxel_size": list(g.transform.voxelSize())}))
        return
    d = np.load(npz)
    v = d["values"]
    origin, spacing = d["origin"][:3], d["spacing"][:3]
    if t is not None:
        v = v[t]
    nz, ny, nx = v.shape
    bg = g.background
    acc = g.getConstAccessor()
    rng = np.random.default_rng(7)
    bad = []
    for _ in range(n):
        i, j, k = (int(rng.integers(m)) for m in (nx, ny, nz))
        ours = v[k, j, i]
        active = abs(ours) < bg
        want = ours if active else (np.float32(bg) if ours >= 0 else np.float32(-bg))
        got, on = acc.probeValue((i, j, k))
        if np.float32(got) != np.float32(want) or bool(on) != bool(active):
            bad.append([i, j, k, float(ours), float(got), bool(on)])
    xf = g.transform
    world_err = max(
        float(np.max(np.abs(np.array(xf.indexToWorld(ijk)) - (origin + spacing * np.array(ijk)))))
        for ijk in ((0, 0, 0), (nx - 1, ny - 1, nz - 1)))
    print(json.dumps({
        "grids": len(grids), "name": g.name, "class": str(g.gridClass), "background": bg,
        "voxel_size": list(xf.voxelSize()), "world_error": world_err,
        "active": g.activeVoxelCount(), "band": int(np.count_nonzero(np.abs(v) < bg)),
        "checked": n, "bad": len(bad), "first_bad": bad[:3],
        "creator": g.metadata.get("creator"),
    }))


if __name__ == "__main__":
    main()

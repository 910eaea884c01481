#!/usr/bin/env python3
"""sdf-from-particles against splashsurf, side by side, on particle sets with a known surface.

  python3 scripts/bench_sdf.py [--tool BIN] [--splashsurf BIN] [--rounds N] [--frame FRAME.npz]
                               [--sets sphere,box,frame] [--extra "ARGS"]

Sets (written here, spacing h = 0.025 on a cubic lattice, particles at cell centres):
  sphere  the lattice points with |x| < 1: 268,083 particles; the true surface is the sphere
          of the set's volume, R = (3 N h^3 / 4 pi)^(1/3)
  box     40 x 28 x 28 lattice points (31,360): the true surface is the lattice's cells' box,
          half a spacing beyond the outer centres (sharp edges and corners)
  frame   a liquid frame given with --frame (timing only: no analytic surface)

Both tools mesh at a cell of h/4: ours `--dx h/4 --spacing h --mesh out.ply`, as a narrow band
(`--sparse`, the row compared) and with --dense-too also as the dense grid; splashsurf
`reconstruct -r=h/2 -l=2.0 -c=0.5 -t=0.6` (its documented defaults for a particle radius of h/2).
The runs alternate (ours, splashsurf, ours, ...) for --rounds rounds; the table gives medians of
wall time and peak RSS (/usr/bin/time) and the ratio ours / splashsurf. Accuracy: each mesh's
vertices' distance to the true surface (rms, max, in h) and the enclosed volume's error.
Prints Markdown for BENCHMARKS.md.
"""
import argparse, os, shlex, statistics, struct, subprocess, sys, tempfile, time
import numpy as np

ap = argparse.ArgumentParser()
ap.add_argument("--tool", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"), "release", "sdf-from-particles"))
ap.add_argument("--splashsurf", default=None)
ap.add_argument("--rounds", type=int, default=3)
ap.add_argument("--frame", default=None)
ap.add_argument("--sets", default="sphere,box")
ap.add_argument("--extra", default="", help="more arguments for sdf-from-particles")
ap.add_argument("--dense-too", action="store_true", help="also time the dense grid (no --sparse)")
args = ap.parse_args()
tmp = tempfile.mkdtemp()
H = 0.025


def lattice(n):
    g = [(np.arange(k) + 0.5) * H for k in n]
    X = np.meshgrid(*g, indexing="ij")
    return np.stack([x.ravel() for x in X], 1)


def make_sets():
    sets = {}
    if "sphere" in args.sets:
        k = int(np.ceil(1.0 / H)) + 1
        P = lattice([2 * k] * 3) - k * H
        P = P[np.linalg.norm(P, axis=1) < 1.0]
        R = (3 * len(P) * H ** 3 / (4 * np.pi)) ** (1 / 3)
        sets["sphere"] = (P, lambda v: np.abs(np.linalg.norm(v, axis=1) - R), 4 / 3 * np.pi * R ** 3, H)
    if "box" in args.sets:
        n = (40, 28, 28)
        P = lattice(n)
        hi = np.array(n) * H

        def box_dist(v):
            # unsigned distance to the surface of the box [0, hi]
            q = np.abs(v - hi / 2) - hi / 2
            out = np.linalg.norm(np.maximum(q, 0), axis=1)
            inside = np.minimum(q.max(1), 0)
            return np.abs(out + inside)

        sets["box"] = (P, box_dist, float(np.prod(hi)), H)
    if "frame" in args.sets and args.frame:
        # the frame's own spacing: its meta.json's, else the median nearest-neighbour distance
        meta = os.path.join(os.path.dirname(os.path.abspath(args.frame)), "meta.json")
        if os.path.exists(meta):
            import json
            h = float(json.load(open(meta))["spacing"])
        else:
            from scipy.spatial import cKDTree
            P = np.load(args.frame)["pos"]
            h = float(np.median(cKDTree(P).query(P[:: max(1, len(P) // 2000)], k=2)[0][:, 1]))
        sets["frame"] = (np.load(args.frame)["pos"].astype(np.float64), None, None, h)
    return sets


def write_npz(path, P):
    np.savez(path, pos=P.astype(np.float32))


def write_ply_points(path, P):
    with open(path, "wb") as f:
        f.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {len(P)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n".encode())
        f.write(P.astype("<f4").tobytes())


def read_mesh_ply(path):
    """Vertices and triangles of a binary little-endian PLY (float xyz, uchar/int face lists)."""
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    nv = nf = 0
    vprops, fmt_list = [], None
    cur = None
    for line in header:
        w = line.split()
        if w[:1] == ["element"]:
            cur = w[1]
            if cur == "vertex":
                nv = int(w[2])
            elif cur == "face":
                nf = int(w[2])
        elif w[:1] == ["property"] and cur == "vertex":
            vprops.append(w[1])
        elif w[:2] == ["property", "list"] and cur == "face":
            fmt_list = (w[2], w[3])
    sizes = {"float": 4, "float32": 4, "double": 8, "float64": 8, "uchar": 1, "uint8": 1, "int": 4, "int32": 4, "uint": 4, "uint32": 4}
    vstride = sum(sizes[p] for p in vprops)
    assert all(p in ("float", "float32") for p in vprops[:3])
    V = np.frombuffer(data, dtype=np.uint8, count=nv * vstride, offset=end).reshape(nv, vstride)
    V = V[:, :12].copy().view("<f4").reshape(nv, 3).astype(np.float64)
    off = end + nv * vstride
    cs, isz = sizes[fmt_list[0]], sizes[fmt_list[1]]
    it = {1: "<u1", 4: "<i4"}[isz]
    F = []
    rec = cs + 3 * isz
    raw = np.frombuffer(data, dtype=np.uint8, count=nf * rec, offset=off).reshape(nf, rec)
    assert (raw[:, 0] == 3).all(), "triangles only"
    F = raw[:, cs:].copy().view(it).reshape(nf, 3).astype(np.int64)
    return V, F


def volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def timed(cmd):
    t = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-f", "%M"] + cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        sys.exit(f"failed: {shlex.join(cmd)}\n{r.stderr}")
    return wall, int(r.stderr.strip().splitlines()[-1]) / 1024


def accuracy(mesh, dist, vol, h):
    V, F = mesh
    if dist is None:
        return len(V), len(F), None, None, None
    d = dist(V) / h
    return len(V), len(F), float(np.sqrt((d ** 2).mean())), float(d.max()), abs(volume(V, F)) / vol - 1.0


sets = make_sets()
print(f"{os.cpu_count()} cores; cells of h/4, {args.rounds} alternated rounds; medians")
print()
print("| set | particles | tool | wall s | peak RSS MiB | vertices | triangles | rms dist (h) | max dist (h) | volume error |")
print("|---|---|---|---|---|---|---|---|---|---|")
ratios = []
for name, (P, dist, vol, h) in sets.items():
    cell = h / 4
    npz, ply = f"{tmp}/{name}.npz", f"{tmp}/{name}.ply"
    write_npz(npz, P)
    write_ply_points(ply, P)
    base = [args.tool, npz, "--dx", str(cell), "--spacing", str(h), "-q"] + shlex.split(args.extra)
    ours_cmd = base + ["--sparse", "-o", f"{tmp}/{name}-band.npz", "--mesh", f"{tmp}/{name}-ours.ply"]
    dense_cmd = base + ["-o", f"{tmp}/{name}-sdf.npz", "--mesh", f"{tmp}/{name}-dense.ply"]
    theirs_cmd = None
    if args.splashsurf:
        theirs_cmd = [args.splashsurf, "reconstruct", ply, "-o", f"{tmp}/{name}-splash.ply",
                      f"-r={h / 2}", "-l=2.0", "-c=0.5", "-t=0.6", "-q"]
    ours, dense, theirs = [], [], []
    for _ in range(args.rounds):
        ours.append(timed(ours_cmd))
        if theirs_cmd:
            theirs.append(timed(theirs_cmd))
        if args.dense_too:
            dense.append(timed(dense_cmd))
    rows = [("sdf-from-particles --sparse", ours, accuracy(read_mesh_ply(f"{tmp}/{name}-ours.ply"), dist, vol, h))]
    if dense:
        rows.append(("sdf-from-particles (dense)", dense, accuracy(read_mesh_ply(f"{tmp}/{name}-dense.ply"), dist, vol, h)))
    if theirs:
        rows.append(("splashsurf 0.14.1", theirs, accuracy(read_mesh_ply(f"{tmp}/{name}-splash.ply"), dist, vol, h)))
    for tool, runs, (nv, nf, rms, mx, verr) in rows:
        w = statistics.median(r[0] for r in runs)
        m = statistics.median(r[1] for r in runs)
        acc = "| – | – | –" if rms is None else f"| {rms:.3f} | {mx:.3f} | {100 * verr:+.2f}%"
        print(f"| {name} | {len(P)} | {tool} | {w:.2f} | {m:.0f} | {nv} | {nf} {acc} |")
    if theirs:
        ratios.append((name, statistics.median(r[0] for r in ours) / statistics.median(r[0] for r in theirs),
                       statistics.median(r[1] for r in ours) / statistics.median(r[1] for r in theirs)))
if ratios:
    print()
    print("| set | wall ours (--sparse) / splashsurf | memory ours / splashsurf |")
    print("|---|---|---|")
    for name, rw, rm in ratios:
        print(f"| {name} | {rw:.2f} | {rm:.2f} |")

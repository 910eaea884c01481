#!/usr/bin/env python3
"""sdf-from-particles at the issue's size: a 3D frame of ~270k particles to a 256^3 SDF.

  python3 scripts/bench_sdf.py FRAME.npz [SDF_BINARY] [SPLASHSURF_BINARY]

Times (wall, peak RSS via /usr/bin/time) our SDF alone and with --mesh on top, the same frame
through splashsurf's reconstruction when its binary is given (the reference a user would pick
instead), and measures accuracy on a jittered-lattice sphere of about the same particle count:
mean and max |phi| at points on the true sphere, in grid cells. Prints Markdown for BENCHMARKS.md.
"""
import os, subprocess, sys, tempfile, time
import numpy as np

frame = sys.argv[1]
tool = sys.argv[2] if len(sys.argv) > 2 else "target/release/sdf-from-particles"
splash = sys.argv[3] if len(sys.argv) > 3 else None
tmp = tempfile.mkdtemp()


def timed(cmd):
    t = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-f", "%M"] + cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stderr}")
    rss_mb = int(r.stderr.strip().splitlines()[-1]) / 1024
    return wall, rss_mb


n = len(np.load(frame)["pos"])
rows = []
w, m = timed([tool, frame, "-o", f"{tmp}/a.npz", "--res", "256", "-q"])
rows.append(("sdf-from-particles (level set + redistancing)", w, m))
w2, m2 = timed([tool, frame, "-o", f"{tmp}/b.npz", "--res", "256", "--mesh", f"{tmp}/b.ply", "-q"])
rows.append(("sdf-from-particles + --mesh (surface nets)", w2, m2))
dims = np.load(f"{tmp}/a.npz")["values"].shape
# the same frame on a full 257^3 cube around it
pos0 = np.load(frame)["pos"]
c0, half = (pos0.min(0) + pos0.max(0)) / 2, (pos0.max(0) - pos0.min(0)).max() / 2 * 1.02
cube_bounds = ",".join(str(v) for v in list(c0 - half) + list(c0 + half))
w4, m4 = timed([tool, frame, "-o", f"{tmp}/c.npz", "--res", "256", "--bounds", cube_bounds, "-q"])
rows.append(("sdf-from-particles on the full 257³ cube", w4, m4))
w5, m5 = timed([tool, frame, "-o", f"{tmp}/c.npz", "--res", "256", "--bounds", cube_bounds, "--mesh", f"{tmp}/c.ply", "-q"])
rows.append(("sdf-from-particles on the full 257³ cube + --mesh", w5, m5))
if splash:
    pos = np.load(frame)["pos"]
    # particle radius from the frame's spacing (median nearest neighbour ~ 2r)
    from scipy.spatial import cKDTree
    d, _ = cKDTree(pos).query(pos[:: max(1, len(pos) // 2000)], k=2)
    r = float(np.median(d[:, 1])) / 2
    lo, hi = pos.min(0), pos.max(0)
    cube = float((hi - lo).max()) / 256
    with open(f"{tmp}/p.ply", "wb") as f:
        f.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pos)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n".encode())
        f.write(pos.astype("<f4").tobytes())
    w3, m3 = timed([splash, "reconstruct", f"{tmp}/p.ply", "-o", f"{tmp}/s.vtk", "-r", str(r), "-l", "2.0", "-c", str(cube / r), "-t", "0.6"])
    rows.append((f"splashsurf reconstruct (reference; r = {r:.4f}, cube = {cube:.4f})", w3, m3))

# sphere accuracy at the same grid resolution
s = 0.0155
R = (3 * n * s ** 3 / (4 * np.pi)) ** (1 / 3)
k = int(np.ceil(R / s)) + 1
g = (np.arange(-k, k + 1) + 0.5) * s
X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
P = P[np.linalg.norm(P, axis=1) < R]
P = P + 0.1 * s * (np.random.default_rng(0).random(P.shape) - 0.5)
np.savez(f"{tmp}/sphere.npz", pos=P.astype(np.float32))
box = 1.15 * R
subprocess.run([tool, f"{tmp}/sphere.npz", "-o", f"{tmp}/sph.npz", "--res", "256", "--bounds",
                ",".join(str(v) for v in [-box] * 3 + [box] * 3), "-q"], check=True)
z = np.load(f"{tmp}/sph.npz")
v, o, h = z["values"], z["origin"], z["spacing"]
from scipy.interpolate import RegularGridInterpolator
ax = [o[a] + h[a] * np.arange(v.shape[2 - a]) for a in range(3)]
f = RegularGridInterpolator((ax[2], ax[1], ax[0]), v)
u = np.random.default_rng(1).normal(size=(20000, 3))
u = R * u / np.linalg.norm(u, axis=1, keepdims=True)
phi = np.abs(f(u[:, ::-1])) / h[0]

print(f"{n} particles, grid {dims[::-1]} nodes, {os.cpu_count()} cores")
print()
print("| run | wall s | peak RSS MB |")
print("|---|---|---|")
for name, w, m in rows:
    print(f"| {name} | {w:.2f} | {m:.0f} |")
print()
print(f"Sphere test ({len(P)} particles, R = {R:.3f}, grid 256 cells across 2.3 R): "
      f"|phi| on the true sphere mean {phi.mean():.3f} cells, max {phi.max():.3f} cells")

#!/usr/bin/env python3
"""eval-metrics points on clouds that differ a lot, beside POT's exact EMD (network simplex).

  python3 scripts/bench_emd.py [--tool BIN] [--n 10000] [--pot-n 4000] [--rounds 3]

Pairs of 3D clouds of N points each (written here, seeded):
  similar   uniform in the unit cube against another uniform sample (the usual case)
  gauss     uniform against a Gaussian blob (sigma 0.1): far transport for the corners
  line      uniform against N points on a line through the cube (issue 38.6's line against a
            drop frame: 76 s before the auction's work was bounded)
  drop      a dense drop (sphere of radius 0.1) against a pool layer (z < 0.1)

For each pair: eval-metrics' wall time (median of --rounds), its emd, its certified lower bound
and the method it reports. At --pot-n points (default 4,000: POT needs the dense n x n cost
matrix) both run on the same pairs: POT's ot.emd (exact, the reference) with its time, and
ours' error against the exact optimum. Prints Markdown for BENCHMARKS.md. POT: pip install pot.
"""
import argparse, json, os, statistics, subprocess, sys, tempfile, time
import numpy as np

ap = argparse.ArgumentParser()
ap.add_argument("--tool", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"), "release", "eval-metrics"))
ap.add_argument("--n", type=int, default=10000)
ap.add_argument("--pot-n", type=int, default=4000)
ap.add_argument("--rounds", type=int, default=3)
args = ap.parse_args()
tmp = tempfile.mkdtemp()


def pair(kind, n, seed):
    r = np.random.default_rng(seed)
    a = r.uniform(0, 1, (n, 3))
    if kind == "similar":
        b = r.uniform(0, 1, (n, 3))
    elif kind == "gauss":
        b = r.normal(0.5, 0.1, (n, 3))
    elif kind == "line":
        t = np.linspace(0, 1, n)
        b = np.stack([t, np.full(n, 0.5), np.full(n, 0.5)], 1)
    else:  # drop against a pool
        v = r.normal(0, 1, (n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        a = np.array([0.5, 0.5, 0.6]) + 0.1 * v * r.uniform(0, 1, (n, 1)) ** (1 / 3)
        b = np.column_stack([r.uniform(0, 1, (n, 2)), r.uniform(0, 0.1, n)])
    return a.astype(np.float32), b.astype(np.float32)


def ours(a, b, name):
    pa, pb = os.path.join(tmp, name + "_a.npy"), os.path.join(tmp, name + "_b.npy")
    np.save(pa, a)
    np.save(pb, b)
    times, out = [], None
    for _ in range(args.rounds):
        t = time.perf_counter()
        p = subprocess.run([args.tool, "points", pa, pb, "--json", "--threads", "2"], capture_output=True, text=True)
        times.append(time.perf_counter() - t)
        if p.returncode != 0:
            sys.exit(f"eval-metrics failed: {p.stderr}")
        out = json.loads(p.stdout)
        out = out[0] if isinstance(out, list) else out
    return statistics.median(times), out


try:
    import ot
except ImportError:
    ot = None

kinds = ["similar", "gauss", "line", "drop"]
print(f"eval-metrics points, {args.n:,} points per cloud, median of {args.rounds} (`python3 scripts/bench_emd.py`):\n")
print("| pair | wall (s) | emd | certified lower bound | gap | method |")
print("|---|---|---|---|---|---|")
for k in kinds:
    a, b = pair(k, args.n, 1)
    t, o = ours(a, b, f"{k}{args.n}")
    gap = (o["emd"] - o["emd_lower_bound"]) / o["emd"] if o["emd"] > 0 else 0.0
    print(f"| {k} | {t:.2f} | {o['emd']:.6g} | {o['emd_lower_bound']:.6g} | {100 * gap:.2f}% | {o['emd_method']} |")

if ot is None:
    print("\n(POT is not installed: pip install pot for the exact reference)")
    sys.exit(0)
n = args.pot_n
print(f"\nAt {n:,} points beside POT {ot.__version__} `ot.emd` (exact network simplex on the dense cost matrix), same pairs:\n")
print("| pair | ours (s) | POT (s) | ours / POT time | exact EMD (POT) | ours − exact |")
print("|---|---|---|---|---|---|")
for k in kinds:
    a, b = pair(k, n, 2)
    t, o = ours(a, b, f"{k}{n}")
    t0 = time.perf_counter()
    M = ot.dist(a.astype(np.float64), b.astype(np.float64))  # squared Euclidean
    w = np.full(n, 1.0 / n)
    exact = float(ot.emd2(w, w, M, numItermax=10**8))
    tp = time.perf_counter() - t0
    print(f"| {k} | {t:.2f} | {tp:.2f} | {t / tp:.2f} | {exact:.6g} | {100 * (o['emd'] / exact - 1):+.3f}% |")

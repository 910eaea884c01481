#!/usr/bin/env python3
"""Paper B's Table 2 terms and the clean-output checks of several sequences against one dense
ground truth, as one table (used by `make demo`).

    scripts/table2.py EVAL_METRICS TRUTH LABEL=SEQ [LABEL=SEQ ...] [--ratio A,B]

Per sequence: `eval-metrics surface SEQ TRUTH` (velocity and acceleration error, variances of
the relative density's first and second differences; lower is better) and `eval-metrics clean
SEQ` (mean points per frame outside the tank or inside an obstacle, mean clumped fraction).
The truth's own clumping is printed as the bar to meet. `--ratio A,B` adds a row with A's
terms divided by B's (how many times lower B is).
"""
import json
import subprocess
import sys


def run(tool, *args):
    out = subprocess.run([tool, *args, "--json"], capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"table2.py: {out.stderr.strip()}")
    return json.loads(out.stdout)


def clean(tool, seq):
    m = run(tool, "clean", seq)
    m = m.get("mean", m)
    return m["outside"], m["clumped"]


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    args = sys.argv[1:]
    ratio = None
    if "--ratio" in args:
        i = args.index("--ratio")
        ratio = args[i + 1].split(",")
        del args[i:i + 2]
    tool, truth, pairs = args[0], args[1], args[2:]
    terms = {}
    print("| sequence | velocity error | acceleration error | density d1 variance | "
          "density d2 variance | outside per frame | clumped |")
    print("|---|---|---|---|---|---|---|")
    for p in pairs:
        label, seq = p.split("=", 1)
        t = run(tool, "surface", seq, truth)
        terms[label] = t
        out, clu = clean(tool, seq)
        print(f"| {label} | {t['velocity_error']:.3e} | {t['acceleration_error']:.3e} | "
              f"{t['density_d1_variance']:.4f} | {t['density_d2_variance']:.4f} | "
              f"{out:.1f} | {100 * clu:.2f}% |")
    if ratio:
        a, b = terms[ratio[0]], terms[ratio[1]]
        keys = ["velocity_error", "acceleration_error", "density_d1_variance",
                "density_d2_variance"]
        cells = " | ".join(f"{a[k] / b[k]:.2f}x" for k in keys)
        print(f"| {ratio[0]} / {ratio[1]} | {cells} | - | - |")
    out, clu = clean(tool, truth)
    print(f"| truth (itself) | - | - | - | - | {out:.1f} | {100 * clu:.2f}% |")


if __name__ == "__main__":
    main()

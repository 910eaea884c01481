#!/usr/bin/env python3
"""Jitter and patch hand-overs of several upsampled runs of one input, as one table (used by
`make demo` and BENCHMARKS.md).

    scripts/jitter_table.py EVAL_METRICS INPUT LABEL=UPSAMPLED [LABEL=UPSAMPLED ...] [--clean TRUTH]

Per run: `eval-metrics jitter UPSAMPLED INPUT --json`, pooled over all frame pairs: the median,
95th and 99th percentile of each output point's motion against the liquid's local motion around
its source (output spacings per frame), the fraction that jump (> 0.5 spacings), and the jump
fractions among points whose owning patch stayed and changed (hand-overs). With --clean TRUTH
also `eval-metrics clean` of each run (mean points outside the tank per frame, clumped fraction)
and the clumped fraction of TRUTH (a simulation) as the bar to meet.
"""
import json
import subprocess
import sys


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    tool, lo = sys.argv[1], sys.argv[2]
    args = sys.argv[3:]
    truth = None
    if "--clean" in args:
        i = args.index("--clean")
        truth = args[i + 1]
        args = args[:i] + args[i + 2:]
    rows = []
    for arg in args:
        label, _, seq = arg.partition("=")
        out = subprocess.run([tool, "jitter", seq, lo, "--json"], capture_output=True, text=True)
        if out.returncode != 0:
            sys.exit(f"jitter_table.py: {out.stderr.strip()}")
        o = json.loads(out.stdout)["overall"]
        rows.append((label, o))
    w = max([34, len("the high-res simulation itself")] + [len(l) for l, _ in rows])
    print(f"{'':<{w}} {'median':>9} {'p95':>8} {'p99':>8} {'jumps':>8} {'owner kept':>11} {'owner changed':>14}")
    for label, o in rows:
        print(f"{label:<{w}} {o['median']:>9.4f} {o['p95']:>8.4f} {o['p99']:>8.4f} "
              f"{100 * o['jump_fraction']:>7.3f}% {100 * o['jump_owner_same']:>10.3f}% "
              f"{100 * o['jump_owner_changed']:>13.3f}%")
    if truth is None:
        return
    def clean(seq):
        out = subprocess.run([tool, "clean", seq, "--json"], capture_output=True, text=True)
        if out.returncode != 0:
            sys.exit(f"jitter_table.py: {out.stderr.strip()}")
        m = json.loads(out.stdout)
        m = m.get("mean", m)
        return m["outside"], m["clumped"]
    print(f"{'clean outputs':<{w}} {'outside the tank (per frame)':>29} {'clumped':>9}")
    for arg in args:
        label, _, seq = arg.partition("=")
        outside, clumped = clean(seq)
        print(f"{label:<{w}} {outside:>29.2f} {100 * clumped:>8.3f}%")
    print(f"{'the high-res simulation itself':<{w}} {'':>29} {100 * clean(truth)[1]:>8.3f}%")


if __name__ == "__main__":
    main()

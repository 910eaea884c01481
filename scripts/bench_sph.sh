#!/usr/bin/env bash
# sph-sim on SPlisHSPlasH's dam-break model scene (preset dam-break-3d-bench), 1 s simulated,
# at the two sizes of the reference measurement. Prints a Markdown table for BENCHMARKS.md.
#
#   scripts/bench_sph.sh [SPH_SIM_BINARY]
#
# Reference: SPlisHSPlasH's IISPH (single precision, 2 threads, Akinci boundary particles) on
# the same scene and machine type, as measured for the issue: 64 ms/step at r = 0.0175 and
# 376 ms/step at r = 0.0106 (mean density error 0.066% and 0.044%). pysplishsplash 2.19.0 from
# PyPI segfaults on import on this machine, so it cannot be re-run here in the same session.
set -euo pipefail
BIN=${1:-${CARGO_TARGET_DIR:-target}/release/sph-sim}
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
echo "| fluid particles | boundary particles | steps | ms/step | iterations/step | mean density error | SPlisHSPlasH IISPH ms/step | ratio |"
echo "|---|---|---|---|---|---|---|---|"
for spec in "0.035 64" "0.0212 376"; do
  set -- $spec
  line=$("$BIN" --scene dam-break-3d-bench --spacing "$1" --duration 1 --threads 2 -o "$OUT/run" 2>&1 | tail -n 1)
  # "...: N fluid + M boundary particles, F frames, S steps (X ms/step), I iterations/step, mean density error E%"
  fluid=$(sed -E 's/.*: ([0-9]+) fluid.*/\1/' <<<"$line")
  bnd=$(sed -E 's/.* \+ ([0-9]+) boundary.*/\1/' <<<"$line")
  steps=$(sed -E 's/.* ([0-9]+) steps.*/\1/' <<<"$line")
  ms=$(sed -E 's/.*\(([0-9.]+) ms\/step\).*/\1/' <<<"$line")
  it=$(sed -E 's/.*, ([0-9.]+) iterations\/step.*/\1/' <<<"$line")
  err=$(sed -E 's/.*mean density error ([0-9.]+%).*/\1/' <<<"$line")
  ratio=$(python3 -c "print(f'{$ms / $2:.2f}')")
  echo "| $fluid | $bnd | $steps | $ms | $it | $err | $2 | $ratio |"
done
echo
echo "($(nproc) cores; command: scripts/bench_sph.sh)"

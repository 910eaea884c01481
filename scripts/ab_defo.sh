#!/usr/bin/env bash
# A/B timing of two builds on this noisy kind of host: runs them alternately and prints the
# min / median / max of each, since only interleaved runs compare here (one binary's figure
# drifts by a third within an hour).
#
#   scripts/ab_defo.sh phase N PHASE A_BENCH B_BENCH
#       PHASE of benches/defo.rs (align|set|vfin|advect|refine|refine-smooth, DEFO_BENCH_PROFILE), N rounds;
#       A_BENCH / B_BENCH: copies of target/release/deps/defo-<hash> from the two builds
#   scripts/ab_defo.sh generate N MODEL_DIR ALPHAS A_BIN B_BIN
#       `defo-train generate --alphas` per-SDF time, N rounds; A_BIN / B_BIN: defo-train builds
#       (the model and an alpha file: BENCH_DIR=DIR python3 scripts/bench_defo_train.py)
#   scripts/ab_defo.sh forms N MODEL_DIR ALPHAS BIN
#       one defo-train build, A = --advection two-pass, B = --advection fused, alternated
set -euo pipefail
mode=$1 n=$2
shift 2
stats() { sort -n | awk '{a[NR]=$1} END {printf "min %.2f  median %.2f  max %.2f ms (%d runs)\n", a[1], a[int((NR+1)/2)], a[NR], NR}'; }
declare -a ta tb
case $mode in
  phase)
    phase=$1 a=$2 b=$3
    for _ in $(seq "$n"); do
      ta+=("$(DEFO_BENCH_PROFILE=$phase "$a" --bench | tail -1 | awk '{print $2}')")
      tb+=("$(DEFO_BENCH_PROFILE=$phase "$b" --bench | tail -1 | awk '{print $2}')")
    done ;;
  generate)
    model=$1 alphas=$2 a=$3 b=$4
    out=$(mktemp -d)
    trap 'rm -rf "$out"' EXIT
    each() { "$1" generate --model "$model" --alphas "$alphas" -o "$out/g" 2>&1 | grep -o '[0-9.]* ms each' | awk '{print $1}'; }
    for _ in $(seq "$n"); do
      ta+=("$(each "$a")")
      tb+=("$(each "$b")")
    done ;;
  forms)
    model=$1 alphas=$2 bin=$3
    out=$(mktemp -d)
    trap 'rm -rf "$out"' EXIT
    each() { "$bin" generate --model "$model" --alphas "$alphas" -o "$out/g" --advection "$1" 2>&1 | grep -o '[0-9.]* ms each' | awk '{print $1}'; }
    for _ in $(seq "$n"); do
      ta+=("$(each two-pass)")
      tb+=("$(each fused)")
    done ;;
  *) echo "ab_defo.sh: mode is phase, generate or forms, not '$mode'" >&2; exit 2 ;;
esac
echo "A $(printf '%s\n' "${ta[@]}" | stats)"
echo "B $(printf '%s\n' "${tb[@]}" | stats)"

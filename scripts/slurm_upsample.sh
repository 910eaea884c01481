#!/usr/bin/env bash
# Upsample a long sequence on a SLURM cluster: one array task per block of frames, all writing
# into one output directory that ends up as what a single process writes.
#
#   pc-patch decompose LOWRES -o DEC --radius R      # once, before the array (seconds per frame)
#   N=$(ls LOWRES/frame_*.npz | wc -l)
#   sbatch --array=0-$(( (N + 9) / 10 - 1 )) scripts/slurm_upsample.sh MODEL LOWRES DEC OUT 10
#
# Task i runs `pc-upsample run --model MODEL LOWRES --patches DEC --part --frames A:B -o OUT`
# for frames A = 10·i to B = A + 10 (the last argument, default 10): it reads the shared
# decomposition instead of computing one, writes its frames atomically under their own numbers
# and leaves the other tasks' frames alone (docs/pc-upsample.md, "Splitting a long sequence by
# frames"). A failed task can be resubmitted alone.
#
#SBATCH --job-name=liquid-upsample
#SBATCH --cpus-per-task=2
#SBATCH --time=02:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
USAGE="usage: sbatch --array=0-K scripts/slurm_upsample.sh MODEL LOWRES DEC OUT [FRAMES_PER_TASK]"
MODEL=${1:?$USAGE}
LOWRES=${2:?$USAGE}
DEC=${3:?$USAGE}
OUT=${4:?$USAGE}
PER=${5:-10}
BIN=${LIQUID_BIN:-target/release}
I=${SLURM_ARRAY_TASK_ID:?not running as a SLURM array task}
A=$((I * PER))
exec "$BIN/pc-upsample" run --model "$MODEL" "$LOWRES" --patches "$DEC" --part \
  --frames "$A:$((A + PER))" -o "$OUT" --threads "${SLURM_CPUS_PER_TASK:-2}" --quiet

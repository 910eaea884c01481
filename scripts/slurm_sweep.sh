#!/usr/bin/env bash
# Run a parameter sweep on a SLURM cluster: one array task per sweep entry.
#
#   N=$(python3 -c "import json, math; print(math.prod(p['steps'] for p in json.load(open('SWEEP.json'))['params']))")
#   sbatch --array=0-$((N - 1)) scripts/slurm_sweep.sh SWEEP.json OUT_DIR
#
# Each task runs `sph-sim sweep SWEEP.json --index $SLURM_ARRAY_TASK_ID -o OUT_DIR`, which writes
# the complete sequence OUT_DIR/run_%05d (with its α in meta.json) and nothing else, so tasks
# never touch each other's files and a failed task can be resubmitted alone (sph-sim resumes an
# interrupted run). When all tasks are done, the rest of the pipeline consumes OUT_DIR like a
# local sweep, e.g.
#
#   sdf-from-particles OUT_DIR --frames 10:11 --res 64 -o sdfs
#   optical-flow-defo endpoints --corners-from sdfs -o defos && optical-flow-defo align defos -o aligned
#   defo-train fit sdfs --psi0 sdfs/run_00000/sdf_00010.npz --aligned aligned -o model
#
#SBATCH --job-name=liquid-sweep
#SBATCH --cpus-per-task=2
#SBATCH --time=01:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
SWEEP=${1:?usage: sbatch --array=0-N scripts/slurm_sweep.sh SWEEP.json OUT_DIR}
OUT=${2:?usage: sbatch --array=0-N scripts/slurm_sweep.sh SWEEP.json OUT_DIR}
BIN=${LIQUID_BIN:-target/release}
exec "$BIN/sph-sim" sweep "$SWEEP" --index "${SLURM_ARRAY_TASK_ID:?not running as a SLURM array task}" \
  -o "$OUT" --threads "${SLURM_CPUS_PER_TASK:-2}" --quiet

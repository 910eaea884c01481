#!/usr/bin/env bash
# A held-out figure for a paper-A model: the model generates the α of the held-out (validation)
# sample farthest from ψ0's α = 0 (largest sum of α: the hardest to reach from ψ0), and
# scripts/plot_sdf4d_slices.py draws its zero contours against the simulated reference and ψ0
# on a vertical slice at a few time nodes.
#
#   scripts/heldout_figure.sh BIN MODEL_DIR SDF_DIR OUT.png [KZ_FRACTION] [TIMES]
#
# KZ_FRACTION (default 0.75: through the stairs' back lane) places the slice along z; TIMES the
# time nodes (default: six spread over the grid's time axis). Needs python3 with numpy and matplotlib.
set -euo pipefail
bin=$1 model=$2 sdfs=$3 out=$4 frac=${5:-0.75} times=${6:-}
name=$(python3 - "$model/model.json" "$sdfs" <<'PY'
import json, os, sys
import numpy as np
v = json.load(open(sys.argv[1]))["validation"]
far = lambda n: float(np.load(os.path.join(sys.argv[2], n))["alpha"].sum())
print(max(v, key=far) if v else "")
PY
)
[ -n "$name" ] || { echo "heldout_figure: $model/model.json lists no held-out samples (train with --val-fraction)"; exit 1; }
ref=$sdfs/$name
read -r alpha kz t <<<"$(python3 - "$ref" "$frac" <<'PY'
import sys
import numpy as np
z = np.load(sys.argv[1])
v = z["values"]
print(",".join(f"{a:.6g}" for a in z["alpha"]), int(round(float(sys.argv[2]) * (v.shape[1] - 1))), v.shape[0])
PY
)"
[ -n "$times" ] || times=$(python3 -c "import sys; t=int(sys.argv[1]); print(','.join(str(round(k*(t-1)/6)) for k in range(1,7)))" "$t")
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$bin/defo-train" generate --model "$model" --alpha "$alpha" -o "$tmp/gen.npz" --quiet
psi0=$(python3 -c "import json,os,sys; m=json.load(open(sys.argv[1])); p=m['psi0']; print(p if os.path.isabs(p) else os.path.join(os.path.dirname(sys.argv[1]), p))" "$model/model.json")
python3 "$(dirname "$0")/plot_sdf4d_slices.py" "$ref" "$tmp/gen.npz" --psi0 "$psi0" --kz "$kz" --times "$times" -o "$out"
echo "heldout_figure: $out (held-out $name, alpha = $alpha, slice z index $kz)"

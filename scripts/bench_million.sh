#!/usr/bin/env bash
# Paper B's Table 3 scale: pc-upsample run on a 3D liquid of 512,000 particles per frame
# (SPlisHSPlasH's dam-break block at spacing 0.0125 m: 80³ particles), r = 8, appendix-B widths
# (k_max 1280), the inference patch radius of 3 input spacings; full coverage (every point in
# a patch) and --surface-only (the paper's inference: interior points become the 2×2×2
# sub-cell pattern), and full coverage with the paper's hand-over (switched, no steady filter:
# what the seamless, steady default costs). Prints seconds per frame and peak memory (GNU time).
#
#   scripts/bench_million.sh [BIN_DIR] [WORK_DIR] [FRAMES]
#
# The model is trained for 2 steps only: the network's cost does not depend on its weights.
set -euo pipefail
BIN=${1:-target/release}
WORK=${2:-bench-million}
FRAMES=${3:-3}
mkdir -p "$WORK"
cd "$WORK"
B=$(cd "$OLDPWD" && cd "$BIN" && pwd)
if [ ! -f lo/meta.json ]; then
  "$B/sph-sim" --scene dam-break-3d-bench --spacing 0.0125 --duration 0.1 --fps 30 -q -o lo
fi
if [ ! -f model/model.json ]; then
  "$B/sph-sim" --scene dam-break-3d --duration 0.1 --fps 100 -q -o hi
  "$B/pc-patch" pairs hi --factor 8 --k-max 1280 --n-max 10240 --patches-per-frame 2 -o pairs.npz -q
  "$B/pc-upsample" fit pairs.npz -o model --epochs 1 --max-steps 2 -q
fi
R=0.0375 # 3 input spacings
/usr/bin/time -f "%e %M" -o dec.time "$B/pc-patch" decompose lo --frames "0:$FRAMES" --radius $R -o dec -q
row() { # label, extra flags
  local label=$1
  shift
  /usr/bin/time -f "%e %M" -o run.time "$B/pc-upsample" run --model model lo --frames "0:$FRAMES" "$@" -o "up-$label" --json -q > run.json
  python3 - "$label" "$FRAMES" <<'PY'
import json, sys
label, frames = sys.argv[1], int(sys.argv[2])
s = json.load(open("run.json"))
wall, kb = open("run.time").read().split()
print(f"| {label} | {s['input_points'] // frames:,} | {s['output_points'] // frames:,} | "
      f"{s['mean_patches']:.0f} | {s['passed_through'] // frames:,} | {float(wall) / frames:.1f} | "
      f"{s['network_seconds'] / frames:.1f} | {int(kb) / 1024 / 1024:.2f} |")
PY
}
read -r dwall dkb < dec.time
echo "pc-patch decompose, $FRAMES frames: $dwall s, peak $((dkb / 1024)) MB"
echo
echo "| coverage | input points / frame | output points / frame | patches / frame | passed through / frame | s / frame | network s / frame | peak GiB |"
echo "|---|---|---|---|---|---|---|---|"
row full --radius $R
row full-switched --radius $R --transitions switch --steady 0
row surface-only --radius $R --surface-only
row full-from-decomposition --patches dec

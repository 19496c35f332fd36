#!/bin/bash
# Score a quadruped model on the three held-out test sets the Table 1 runs use and print one line per set.
# Usage: scripts/eval_test_sets.sh NAME MODEL OUTDIR
#   test sets: /work/exp/q997, q998 (600 images; Chamfer on every 1000th) and q999 (240; Chamfer on every 4th)
#   writes OUTDIR/eval_NAME_SEED.json and .log
set -e
name=$1 model=$2 out=$3
cd "$(dirname "$0")/.." && source .venv/bin/activate
export OMP_NUM_THREADS=1
for s in 997 998 999; do
  ce=1000; [ $s = 999 ] && ce=4
  python -m vmr evaluate --checkpoint "$model" --data /work/exp/q$s --split test --chamfer-every $ce --renderer drjit \
    --json "$out/eval_${name}_$s.json" > "$out/eval_${name}_$s.log" 2>&1
done
python3 - "$name" "$out" <<'PY'
import json, sys
name, out = sys.argv[1:]
nan = float("nan")
for s in (997, 998, 999):
    groups = json.load(open(f"{out}/eval_{name}_{s}.json"))["groups"]
    row = []
    for k in ("seen", "held_out"):
        v = groups[k]
        pck = nan if v["pck"] is None else v["pck"]  # None: a model without keypoints
        cd = v.get("chamfer_symmetric") or nan
        row.append(f"{k} n={v['images']} iou={v['iou']:.3f} pck={pck:.3f} cd={cd:.3f}")
    print(name, s, " | ".join(row))
PY

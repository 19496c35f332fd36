#!/bin/bash
# $1 name, $2 model file: the three test sets (seed 997, 998: 600 images; 999: 240)
cd /work/main && source .venv/bin/activate
export OMP_NUM_THREADS=1
for s in 997 998 999; do
  ce=1000; [ $s = 999 ] && ce=4
  python -m vmr evaluate --checkpoint $2 --data /work/exp/q$s --split test --chamfer-every $ce --renderer drjit \
    --json /work/q14/eval_$1_$s.json > /work/q14/eval_$1_$s.log 2>&1
done
python3 - "$1" <<'PY'
import json, sys
n = sys.argv[1]
for s in (997, 998, 999):
    g = json.load(open(f"/work/q14/eval_{n}_{s}.json"))["groups"]
    row = []
    for k in ("seen", "held_out"):
        v = g[k]
        cd = v.get("chamfer_symmetric") or float("nan")
        pk = v["pck"] if v["pck"] is not None else float("nan")
        row.append(f"{k} n={v['images']} iou={v['iou']:.3f} pck={pk:.3f} cd={cd:.3f}")
    print(n, s, " | ".join(row))
PY

#!/bin/bash
# usage: eval_bird.sh NAME MODEL: score a bird model on b997, b998 (Chamfer every 4th) and bflam995 (300 flamingo images)
cd /work/main && source .venv/bin/activate && export OMP_NUM_THREADS=1
for s in b997 b998 bflam995; do
  python -m vmr evaluate --checkpoint "$2" --data /work/exp/$s --split test --chamfer-every 4 --renderer drjit --quiet \
    --json /work/q18/eval_$1_$s.json > /work/q18/eval_$1_$s.log 2>&1
done
python3 - "$1" <<'PY'
import json, sys
n = sys.argv[1]
for s in ("b997", "b998", "bflam995"):
    g = json.load(open(f"/work/q18/eval_{n}_{s}.json"))["groups"]
    print(n, s, " | ".join(f"{k} n={v['images']} iou={v['iou']:.3f} pck={v['pck']:.3f} cd={v['chamfer_symmetric']:.3f}"
                           for k, v in g.items() if k != "all" and v["images"]))
PY

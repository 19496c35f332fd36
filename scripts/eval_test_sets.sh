#!/bin/bash
# Score a model on held-out test sets and print one line per set, then the image-weighted means over the sets.
# Usage: [TEST_SETS="..."] [CHAMFER_EVERY=K] [PREFIX=P] scripts/eval_test_sets.sh NAME MODEL OUTDIR
#   TEST_SETS: folders under /work/exp (default the quadruped Table 1 sets "q997 q998 q999"; q997 and q998 hold
#   600 images, q999 240); CHAMFER_EVERY: Chamfer on every K-th image (default 1000, and 4 on q999);
#   writes OUTDIR/${PREFIX:-eval}_NAME_SET.json and .log, SET without a leading "q" (eval_NAME_997.json).
set -e
name=$1 model=$2 out=$3 prefix=${PREFIX:-eval}
sets=${TEST_SETS:-q997 q998 q999}
cd "$(dirname "$0")/.." && source .venv/bin/activate
export OMP_NUM_THREADS=1
for set in $sets; do
  ce=1000; [ "$set" = q999 ] && ce=4
  python -m vmr evaluate --checkpoint "$model" --data "/work/exp/$set" --split test --chamfer-every "${CHAMFER_EVERY:-$ce}" \
    --renderer drjit --json "$out/${prefix}_${name}_${set#q}.json" > "$out/${prefix}_${name}_${set#q}.log" 2>&1
done
python3 - "$name" "$out/${prefix}_${name}" $(for set in $sets; do echo "${set#q}"; done) <<'PY'
import json, sys
name, stem, sets = sys.argv[1], sys.argv[2], sys.argv[3:]
nan = float("nan")
pooled = {}  # group -> metric -> (sum of value x images, images)


def cell(v, k):
    x = v.get(k)  # iou_hard is absent from JSONs written before vmr evaluate reported it
    return nan if x is None else x  # pck None: a model without keypoints; chamfer None: not scored


for s in sets:
    groups = json.load(open(f"{stem}_{s}.json"))["groups"]
    row = []
    for k in ("seen", "held_out"):
        v = groups[k]
        if not v["images"]:  # a set of the held-out animal alone has no seen images
            continue
        row.append(f"{k} n={v['images']} iou_hard={cell(v, 'iou_hard'):.3f} iou_soft={v['iou']:.3f} "
                   f"pck={cell(v, 'pck'):.3f} cd={cell(v, 'chamfer_symmetric'):.3f}")
        for m in ("iou_hard", "iou", "pck"):
            tot, n = pooled.setdefault(k, {}).get(m, (0.0, 0))
            pooled[k][m] = (tot + cell(v, m) * v["images"], n + v["images"])
    print(name, s, " | ".join(row))
row = [f"{k} n={p['iou'][1]} " + " ".join(f"{m if m != 'iou' else 'iou_soft'}={t / n:.3f}" for m, (t, n) in p.items())
       for k, p in pooled.items()]
print(name, "pooled", " | ".join(row))
PY

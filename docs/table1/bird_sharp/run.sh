#!/bin/bash
# Twenty-third session: the bird's chain from step 0 with the quadruped's recipe (keypoint weight 1, no stem max
# pool, procedural backgrounds, Adam 3e-4 -> 1e-4 at 80 %, sigma / 4 from 72 %: base_lr3e-4_nopool_kp1_step_sharp)
# on gen.sh's collections: stage 1 for STEPS1 (default 7,000) steps, then stage 2 (identity bases, vertex keypoints,
# sigma / 4: stage2_lr1e-4_warm01_nopool_kp1_kpvert_sharp) for STEPS2 (default 1,000). Two threads, batch 16.
# usage: run.sh OUT: resumes what OUT holds; logs OUT.log (stage 1) and OUT_s2.log (stage 2).
cd /work/main && source .venv/bin/activate
out=$1
DATA=$(ls -d /work/q23/data/part* | paste -sd, -)
export OMP_NUM_THREADS=${THREADS:-2} OMP_WAIT_POLICY=PASSIVE
if ! grep -q "^exit 0" "$out.log" 2>/dev/null; then
  start=""; [ -f "$out/stage1.ckpt.pt" ] && start="--resume"
  python -m vmr train --data "$DATA" --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
    --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out "$out" --stage1-steps "${STEPS1:-7000}" \
    --config configs/train/base_lr3e-4_nopool_kp1_step_sharp.json --val-every 1000 --stages stage1 $start >> "$out.log" 2>&1
  rc=$?; echo "exit $rc" >> "$out.log"; [ $rc = 0 ] || exit $rc
fi
THREADS=${THREADS:-2} exec "$(dirname "$0")/../run_stage2.sh" "${out}_s2" "$out/stage1.model.pt" "/work/q23/data/part*" \
  "${STEPS2:-1000}" stage2_lr1e-4_warm01_nopool_kp1_kpvert_sharp 500

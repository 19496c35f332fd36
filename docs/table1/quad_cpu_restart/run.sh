#!/bin/bash
# The twentieth session's quadruped stage 1, from scratch: every checkpoint of the nineteenth session's chain
# (bgl1 -> pq23, about 23k CPU steps) was lost with the machine, so this run starts again with the recipe that
# chain ended on, on the same collections: keypoint weight 1, no stem max pool, procedural backgrounds, the 14 x 450
# ro.me + Quaternius collections (../quad_cpu_bg/gen.sh) and the 6 x 450 procedural quadrupeds (../quad_cpu_procq/gen.sh),
# Adam 3e-4 dropping to 1e-4 at 80 % of 24,000 steps (base_lr3e-4_nopool_kp1_step). Two threads, batch 16.
# usage: run.sh OUT [RESTART_WEIGHTS]: resumes OUT's checkpoint if there is one, else restarts from RESTART_WEIGHTS
# (fp16 weights exported at a session's end, models/continue/) if given, else starts at step 0; log OUT.log.
# CONFIG (environment) replaces the training config file, THREADS the 2 threads, DATA the comma-separated
# collections, STEPS1 the 24,000 steps.
cd /work/main && source .venv/bin/activate
DATA=${DATA:-$(ls -d /work/q17/data/part* /work/q19/pdata/part* | paste -sd, -)}
export OMP_NUM_THREADS=${THREADS:-2} OMP_WAIT_POLICY=PASSIVE
start=""
if [ -f "$1/stage1.ckpt.pt" ]; then start="--resume"; elif [ -n "$2" ]; then start="--restart-from $2"; fi
python -m vmr train --data "$DATA" --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out "$1" --stage1-steps "${STEPS1:-24000}" \
  --config "${CONFIG:-configs/train/base_lr3e-4_nopool_kp1_step.json}" --val-every 1000 --stages stage1 $start >> "$1.log" 2>&1
echo "exit $?" >> "$1.log"

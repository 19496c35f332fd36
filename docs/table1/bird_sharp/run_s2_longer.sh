#!/bin/bash
# Twenty-third session: run.sh's stage 2 (1,000 steps) continued to STEPS2 (default 2,000) steps from its checkpoint's (FROM: another)
# weights (--restart-from: fresh Adam, rate ramped over 200 steps), same config and data. usage: run_s2_longer.sh OUT
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q23/data/part* | paste -sd, -)
export OMP_NUM_THREADS=${THREADS:-2} OMP_WAIT_POLICY=PASSIVE
python -m vmr train --data "$DATA" --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out "$1" --stage2-steps "${STEPS2:-2000}" \
  --config configs/train/stage2_lr1e-4_warm01_nopool_kp1_kpvert_sharp.json --val-every 500 --stages stage2 \
  --bases-from identities --restart-from "${FROM:-/work/q23/bs_s2/stage2.ckpt.pt}" >> "$1.log" 2>&1
echo "exit $?" >> "$1.log"

#!/bin/bash
# the keypoint-1 stage 1 (seed 0) extended from 3000 to 6000 steps by --resume (camera warm-up was the first 600 steps)
# (the run resumed a copy of /work/q14/kp1, the seed-0 keypoint-1 stage 1 at step 3000, into /work/q14/kp1x)
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q12/data/part* | paste -sd, -)
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out /work/q14/kp1x --stage1-steps 6000 \
  --config configs/train/base_lr3e-4_nopool_kp1.json --val-every 1000 --stages stage1 --resume >> /work/q14/kp1x.log 2>&1
echo "exit $?" >> /work/q14/kp1x.log

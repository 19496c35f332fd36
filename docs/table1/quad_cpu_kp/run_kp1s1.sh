#!/bin/bash
# stage 1 with the keypoint weight 1 instead of 5 (reduced CPU scale): quadruped, nopool recipe, seed 1, 3000 steps, one thread
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q12/data/part* | paste -sd, -)
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
resume=""; [ -f /work/q14/kp1s1/stage1.ckpt.pt ] && resume="--resume"
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 1 --norm group --out /work/q14/kp1s1 --stage1-steps 3000 \
  --config configs/train/base_lr3e-4_nopool_kp1.json --val-every 1000 --stages stage1 $resume >> /work/q14/kp1s1.log 2>&1
echo "exit $?" >> /work/q14/kp1s1.log

#!/bin/bash
# stage 2 (identity bases, keypoint 1) from the keypoint-1 stage 1: 2500 steps, one thread
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q12/data/part* | paste -sd, -)
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
resume=""; [ -f /work/q14/kp1_s2/stage2.ckpt.pt ] && resume="--resume"
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out /work/q14/kp1_s2 --stage2-steps 2500 \
  --config configs/train/stage2_lr1e-4_warm01_nopool_kp1.json --val-every 1250 --stages stage2 --bases-from identities \
  --init-model /work/q14/kp1/stage1.model.pt $resume >> /work/q14/kp1_s2.log 2>&1
echo "exit $?" >> /work/q14/kp1_s2.log

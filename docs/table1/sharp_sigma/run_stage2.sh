#!/bin/bash
# wait for the sharp4 stage 1 to finish, then run stage 2 (identity bases, vertex keypoints, sigma / 4) with 2 threads
while ! grep -q "^exit 0" /work/q21/sharp4.log 2>/dev/null; do sleep 20; done
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q17/data/part* /work/q19/pdata/part* | paste -sd, -)
export OMP_NUM_THREADS=2 OMP_WAIT_POLICY=PASSIVE
resume=""; [ -f /work/q21/s2/stage2.ckpt.pt ] && resume="--resume"
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out /work/q21/s2 --stage2-steps 2000 \
  --config configs/train/stage2_lr1e-4_warm01_nopool_kp1_kpvert_sharp.json --val-every 500 --stages stage2 --bases-from identities \
  --init-model /work/q21/sharp4/stage1.model.pt $resume >> /work/q21/s2.log 2>&1
echo "exit $?" >> /work/q21/s2.log

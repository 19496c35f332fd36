#!/bin/bash
# usage: run_stage1_more.sh OUT STEPS: continue the keypoint-1 stage 1 (seed 0, run_kp1.sh's settings) in OUT to STEPS
# steps by --resume (OUT holds a copy of the shorter run's folder); log OUT.log, one thread
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q12/data/part* | paste -sd, -)
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out $1 --stage1-steps $2 \
  --config configs/train/base_lr3e-4_nopool_kp1.json --val-every 1000 --stages stage1 --resume >> $1.log 2>&1
echo "exit $?" >> $1.log

#!/bin/bash
# stage 2 (identity bases, keypoint weight 1, stage-1 template vertices as the 3-D keypoints in the full phase too)
# usage: run_stage2_kpvert.sh OUT INIT_MODEL DATA_GLOB STEPS   (one thread; resumes if OUT has a checkpoint)
cd /work/main && source .venv/bin/activate
DATA=$(ls -d $3 | paste -sd, -)
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
resume=""; [ -f $1/stage2.ckpt.pt ] && resume="--resume"
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out $1 --stage2-steps $4 \
  --config configs/train/stage2_lr1e-4_warm01_nopool_kp1_kpvert.json --val-every 500 --stages stage2 --bases-from identities \
  --init-model $2 $resume >> $1.log 2>&1
echo "exit $?" >> $1.log

#!/bin/bash
# usage: run_stage1.sh OUT SEED STEPS: the keypoint-1 quadruped stage 1 (nopool recipe, reduced CPU scale) in OUT,
# one thread; resumes if OUT has a checkpoint (a longer STEPS extends a shorter run); log OUT.log.
# DATA (comma-separated collections) and CONFIG override the defaults below.
cd /work/main && source .venv/bin/activate
DATA=${DATA:-$(ls -d /work/q12/data/part* | paste -sd, -)}
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
resume=""; [ -f $1/stage1.ckpt.pt ] && resume="--resume"
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed $2 --norm group --out $1 --stage1-steps $3 \
  --config ${CONFIG:-configs/train/base_lr3e-4_nopool_kp1.json} --val-every 1000 --stages stage1 $resume >> $1.log 2>&1
echo "exit $?" >> $1.log

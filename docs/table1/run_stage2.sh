#!/bin/bash
# usage: run_stage2.sh OUT INIT_MODEL DATA_GLOB STEPS CONFIG VAL_EVERY: stage 2 (identity bases) from INIT_MODEL with
# configs/train/CONFIG.json, seed 0, one thread (THREADS in the environment: more); resumes if OUT has a checkpoint;
# log OUT.log
cd /work/main && source .venv/bin/activate
DATA=$(ls -d $3 | paste -sd, -)
export OMP_NUM_THREADS=${THREADS:-1} OMP_WAIT_POLICY=PASSIVE
resume=""; [ -f $1/stage2.ckpt.pt ] && resume="--resume"
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out $1 --stage2-steps $4 \
  --config configs/train/$5.json --val-every $6 --stages stage2 --bases-from identities \
  --init-model $2 $resume >> $1.log 2>&1
echo "exit $?" >> $1.log

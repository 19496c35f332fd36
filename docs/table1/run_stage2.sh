#!/bin/bash
# usage: run_stage2.sh OUT INIT_MODEL DATA_GLOB STEPS CONFIG VAL_EVERY: stage 2 (identity bases) from INIT_MODEL with
# configs/train/CONFIG.json, seed 0, one thread (THREADS in the environment: more); resumes if OUT has a checkpoint;
# log OUT.log. RESTART_FROM (environment): a stage-2 checkpoint or model file whose weights a new OUT continues
# (--restart-from: fresh Adam) instead of starting from INIT_MODEL.
cd /work/main && source .venv/bin/activate
DATA=$(ls -d $3 | paste -sd, -)
export OMP_NUM_THREADS=${THREADS:-1} OMP_WAIT_POLICY=PASSIVE
init=""; [ -n "$2" ] && init="--init-model $2"  # INIT_MODEL may be "" with RESTART_FROM
if [ -f $1/stage2.ckpt.pt ]; then start="$init --resume"  # --resume refuses --restart-from
elif [ -n "$RESTART_FROM" ]; then start="--restart-from $RESTART_FROM"; else start=$init; fi
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out $1 --stage2-steps $4 \
  --config configs/train/$5.json --val-every $6 --stages stage2 --bases-from identities \
  $start >> $1.log 2>&1
echo "exit $?" >> $1.log

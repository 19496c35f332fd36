#!/bin/bash
# usage: run_sharp.sh OUT CONFIG RESTART_WEIGHTS
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q17/data/part* /work/q19/pdata/part* | paste -sd, -)
export OMP_NUM_THREADS=${THREADS:-2} OMP_WAIT_POLICY=PASSIVE
start=""
if [ -f "$1/stage1.ckpt.pt" ]; then start="--resume"; elif [ -n "$3" ]; then start="--restart-from $3"; fi
python -m vmr train --data "$DATA" --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out "$1" --stage1-steps 24000 \
  --config $2 --val-every 1000 --stages stage1 $start >> "$1.log" 2>&1
echo "exit $?" >> "$1.log"

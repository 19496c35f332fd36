#!/bin/bash
# $1 name, $2 config, $3 seed, $4 init model: bird stage 2 (as /work/s1exp/run2.sh)
cd /work/main && source .venv/bin/activate
while [ ! -f $4 ]; do sleep 10; done
DATA=$(ls -d /work/birdcpu/data/part* | paste -sd, -)
export OMP_NUM_THREADS=${THREADS:-1}
resume=""; [ -d /work/birdcpu/$1 ] && resume="--resume"
python -m vmr train --data "$DATA" --out /work/birdcpu/$1 --device cpu --renderer drjit --batch-size 16 \
  --stage2-steps ${STEPS:-2000} --uv-size 64,128 --texels-per-side 4 --config $2 \
  --save-every 250 --val-every 500 --template-lr 1e-3 --stages stage2 --init-model $4 --seed ${3:-0} $resume 2>&1 \
  | tr '\r' '\n' | grep -v "it/s\]$" > /work/birdcpu/$1.log

#!/bin/bash
# $1 name, $2 config, $3 seed: bird stage 1, as /work/s1exp/run.sh on the bird collection
cd /work/main && source .venv/bin/activate
while [ ! -f /work/birdcpu/data_done ]; do sleep 5; done
DATA=$(ls -d /work/birdcpu/data/part* | paste -sd, -)
export OMP_NUM_THREADS=1
resume=""; [ -d /work/birdcpu/$1 ] && resume="--resume"
python -m vmr train --data "$DATA" --out /work/birdcpu/$1 --device cpu --renderer drjit --batch-size 16 \
  --stage1-steps 3000 --uv-size 64,128 --texels-per-side 4 --config $2 \
  --save-every 250 --val-every 1000 --template-lr 1e-3 --stages stage1 --seed ${3:-0} $resume 2>&1 \
  | tr '\r' '\n' | grep -v "it/s\]$" > /work/birdcpu/$1.log

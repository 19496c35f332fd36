#!/bin/bash
# bird stage 2 through the package path: K-means of identity means (bases_from=identities)
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/birdcpu/data/part* | paste -sd, -)
export OMP_NUM_THREADS=${THREADS:-2}
resume=""; [ -d /work/birdcpu/$1 ] && resume="--resume"
python -m vmr train --data "$DATA" --out /work/birdcpu/$1 --device cpu --renderer drjit --batch-size 16 \
  --stage2-steps 2000 --uv-size 64,128 --texels-per-side 4 --config configs/train/stage2_lr1e-4_warm01_nopool.json \
  --save-every 250 --val-every 500 --template-lr 1e-3 --stages stage2 --init-model /work/birdcpu/np0/stage1.model.pt \
  --bases-from identities --seed 0 $resume > /work/birdcpu/$1.log 2>&1

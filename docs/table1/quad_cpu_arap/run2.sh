#!/bin/bash
# ARAP ablation at a reduced CPU scale: one GroupNorm stage 1 (nopool recipe, seed 0, two threads),
# then two stage 2 runs from it, in parallel (one thread each), identical but for the ARAP weight
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q12/data/part* | paste -sd, -)
common="--data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 --template-lr 1e-3 --save-every 250 --seed 0"
resume=""; [ -d /work/q12/s1 ] && resume="--resume"
OMP_NUM_THREADS=2 python -m vmr train $common --out /work/q12/s1 --stage1-steps 1200 --config configs/train/base_lr3e-4_nopool.json \
  --val-every 600 --stages stage1 $resume > /work/q12/s1.log 2>&1
s2() {
  resume=""; [ -d /work/q12/$1 ] && resume="--resume"
  OMP_NUM_THREADS=1 python -m vmr train $common --out /work/q12/$1 --stage2-steps 1200 --config $2 --val-every 600 --stages stage2 \
    --init-model /work/q12/s1/stage1.model.pt $resume > /work/q12/$1.log 2>&1
}
s2 arap configs/train/stage2_lr1e-4_warm01_nopool.json & s2 noarap /work/q12/stage2_lr1e-4_warm01_nopool_noarap.json & wait
echo done > /work/q12/run2_done

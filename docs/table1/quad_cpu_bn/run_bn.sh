#!/bin/bash
# ACMR (BatchNorm) at the twelfth session's reduced CPU scale: the same data, recipe, seed and
# steps as docs/table1/quad_cpu_arap (GroupNorm stage 1 + stage 2 with ARAP 10), but --norm batch
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/q12/data/part* | paste -sd, -)
common="--data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 --template-lr 1e-3 --save-every 250 --seed 0 --norm batch"
resume=""; [ -d /work/q13/bn_s1 ] && resume="--resume"
OMP_NUM_THREADS=2 python -m vmr train $common --out /work/q13/bn_s1 --stage1-steps 1200 --config configs/train/base_lr3e-4_nopool.json \
  --val-every 600 --stages stage1 $resume > /work/q13/bn_s1.log 2>&1 || exit 1
resume=""; [ -d /work/q13/bn_arap ] && resume="--resume"
OMP_NUM_THREADS=2 python -m vmr train $common --out /work/q13/bn_arap --stage2-steps 1200 --config configs/train/stage2_lr1e-4_warm01_nopool.json \
  --val-every 600 --stages stage2 --init-model /work/q13/bn_s1/stage1.model.pt $resume > /work/q13/bn_arap.log 2>&1 || exit 1
echo done > /work/q13/run_done

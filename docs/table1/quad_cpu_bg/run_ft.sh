#!/bin/bash
# usage: [DATA=DIR,DIR,...] run_ft.sh OUT STEPS: resume the forked stage-1 run in OUT (made by fork_ckpt.py, config
# OUT.config.json) to STEPS with the keypoint-1 quadruped recipe (reduced CPU scale, one thread); log OUT.log.
# DATA defaults to the synthetic-background collections /work/q12/data/part100-113.
cd /work/main && source .venv/bin/activate
DATA=${DATA:-$(ls -d /work/q12/data/part* | paste -sd, -)}
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
python -m vmr train --data $DATA --device cpu --renderer drjit --batch-size 16 --uv-size 64,128 --texels-per-side 4 \
  --template-lr 1e-3 --save-every 250 --seed 0 --norm group --out $1 --stage1-steps $2 \
  --config $1.config.json --val-every 1000 --stages stage1 --resume >> $1.log 2>&1
echo "exit $?" >> $1.log

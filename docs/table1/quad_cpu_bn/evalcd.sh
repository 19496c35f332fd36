#!/bin/bash
cd /work/main && source .venv/bin/activate
export OMP_NUM_THREADS=1
for s in 997 998; do
  python -m vmr evaluate --checkpoint $2 --data /work/exp/q$s --split test --chamfer-every 2 --renderer drjit \
    --json /work/q13/evalcd_$1_$s.json > /work/q13/evalcd_$1_$s.log 2>&1
done

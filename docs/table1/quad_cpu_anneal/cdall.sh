#!/bin/bash
# usage: cdall.sh NAME MODEL: Chamfer on every image of the quadruped test sets 997 and 998
cd /work/main && source .venv/bin/activate && export OMP_NUM_THREADS=1
for s in 997 998; do
  python -m vmr evaluate --checkpoint "$2" --data /work/exp/q$s --split test --chamfer-every 1 --renderer drjit --quiet \
    --json /work/q18/cdall_$1_$s.json > /work/q18/cdall_$1_$s.log 2>&1
done
echo done >> /work/q18/cdall_$1.done

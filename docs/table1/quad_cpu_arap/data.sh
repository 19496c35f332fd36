#!/bin/bash
# the eighth session's quadruped training collections: 14 x 450, synthetic backgrounds, seeds 100-113
cd /work/main && source .venv/bin/activate
export OMP_NUM_THREADS=1
gen() { for s in "$@"; do python -m vmr data collection --assets ro_me_quadrupeds,quaternius --hold-out horse --n 450 \
  --size 64 --renderer fast --zbuffer torch --background synthetic --seed $s --out /work/q12/data/part$s > /work/q12/data_$s.log 2>&1; done; }
gen 100 102 104 106 108 110 112 & gen 101 103 105 107 109 111 113 & wait
echo done > /work/q12/data_done

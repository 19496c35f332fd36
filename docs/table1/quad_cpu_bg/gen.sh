#!/bin/bash
# The 14 x 450 quadruped training collections of /work/q12/data (seeds 100-113: same animals, frames and cameras)
# drawn again with --background procedural, into /work/q17/data/part100-113 (about 35 s each here).
cd /work/main && source .venv/bin/activate
export OMP_NUM_THREADS=1
for s in $(seq 100 113); do
  python -m vmr data collection --assets ro_me_quadrupeds,quaternius --hold-out horse --n 450 --size 64 --renderer fast \
    --zbuffer torch --background procedural --seed $s --out /work/q17/data/part$s > /work/q17/gen_$s.log 2>&1 || echo "fail $s"
done

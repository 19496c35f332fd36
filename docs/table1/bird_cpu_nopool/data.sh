#!/bin/bash
cd /work/main && source .venv/bin/activate
export OMP_NUM_THREADS=1
gen() { for s in "$@"; do python -m vmr data collection --assets ro_me_birds,procedural_birds --hold-out flamingo --n 600 \
  --size 64 --renderer fast --zbuffer torch --background mixed --seed $s --out /work/birdcpu/data/part$s > /work/birdcpu/data_$s.log 2>&1; done; }
gen 100 102 104 106 & gen 101 103 105 & wait
echo done > /work/birdcpu/data_done

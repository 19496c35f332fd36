#!/bin/bash
# the ninth-session bird collections (docs/table1/bird_cpu_nopool/data.sh), same seeds, with procedural backgrounds
cd /work/main && source .venv/bin/activate
export OMP_NUM_THREADS=1
for s in $(seq 100 106); do
  python -m vmr data collection --assets ro_me_birds,procedural_birds --hold-out flamingo --n 600 --size 64 --renderer fast \
    --zbuffer torch --background procedural --seed $s --out /work/q18/bdata/part$s > /work/q18/bgen_$s.log 2>&1 || echo "fail $s"
done
echo "exit gen" >> /work/q18/bgen.done

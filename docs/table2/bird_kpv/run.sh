#!/bin/bash
# Sixteenth session: the bird stage 2 with vertex keypoints, scored and put through `vmr demo` beside the shipped
# bird.pt and its own stage 1 (one thread each, one vmr train beside them).
# stage 2 (2,000 steps) from the keypoint-1 stage 1 (docs/table1/bird_cpu_nopool/run1_kp1.sh):
#   docs/table1/run_stage2_kpvert.sh /work/q16/bird_kpv /work/q15/bird_kp1/stage1.model.pt "/work/birdcpu/data/part*" 2000
cd /work/main && source .venv/bin/activate && export OMP_NUM_THREADS=1
# a flamingo-only test set: 300 images of the held-out animal, seed 995, which no run trained on
python -m vmr data collection --assets ro_me/flamingo --hold-out flamingo --n 300 --size 64 --renderer fast --zbuffer torch \
  --background mixed --seed 995 --out /work/exp/bflam995
mkdir -p /work/q16/birdmodels /work/q16/birdmodels_s1
cp /work/q16/bird_kpv/stage2.model.pt /work/q16/birdmodels/bird.pt
cp /work/q15/bird_kp1/stage1.model.pt /work/q16/birdmodels_s1/bird.pt
for m in shipped:models/bird.pt kpv:/work/q16/bird_kpv/stage2.model.pt s1:/work/q15/bird_kp1/stage1.model.pt; do
  n=${m%%:*}; f=${m#*:}
  python -m vmr evaluate --checkpoint $f --data /work/exp/bflam995 --split test --chamfer-every 4 --renderer drjit --quiet \
    --json /work/q16/eval_flam995_$n.json
done
for s in 997 998; do
  python -m vmr evaluate --checkpoint /work/q16/bird_kpv/stage2.model.pt --data /work/exp/b$s --split test \
    --chamfer-every 4 --renderer drjit --quiet --json /work/q16/eval_bird_kpv_$s.json
done
# the demo with each model, 40 iterations a window for all three (the shipped demo's count)
python -m vmr demo --models-dir /work/q16/birdmodels --iterations 40 --out /work/q16/demo_kpv
python -m vmr demo --models-dir /work/q16/birdmodels_s1 --iterations 40 --out /work/q16/demo_s1
python -m vmr demo --iterations 40 --out /work/q16/demo_shipped

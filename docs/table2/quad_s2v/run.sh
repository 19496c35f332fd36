#!/bin/bash
# Table 2 on the rendered horse video (the held-out animal; docs/table2_results.md's protocol): the shipped quadruped
# untuned beside the stage 2 s2v (docs/table1/quad_cpu_procq/runs.sh), which is also tuned (all losses; without the
# invariance losses); the shipped model's tuned rows on the same video are docs/table2/blend/horse.md.
cd /work/main && source .venv/bin/activate && export OMP_NUM_THREADS=1
V=/work/q19/video_horse
[ -d $V ] || python -m vmr data video --asset ro_me/horse --frames 70 --size 64 --renderer fast --background mixed \
  --seed 7 --no-mp4 --out $V
python -m vmr evaluate-video --checkpoint shipped=models/quadruped.pt --checkpoint s2v=/work/q19/s2v/stage2.model.pt \
  --video $V --renderer drjit --quiet --out /work/q19/t2_horse
# the same on the DAVIS dog clip (a real video; no quadruped model trained on its backgrounds)
D=../shared/data/davis2016
python -m vmr evaluate-video --checkpoint shipped=models/quadruped.pt --checkpoint s2v=/work/q19/s2v/stage2.model.pt \
  --video $D/JPEGImages/480p/dog --masks $D/Annotations/480p/dog --renderer drjit --quiet --out /work/q19/t2_dog

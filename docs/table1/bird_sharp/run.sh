#!/bin/bash
# Twenty-third session: the bird's chain from step 0 with the quadruped's recipe (keypoint weight 1, no stem max
# pool, procedural backgrounds, Adam 3e-4 -> 1e-4 at 80 %, sigma / 4 from 72 %: base_lr3e-4_nopool_kp1_step_sharp)
# on gen.sh's collections: stage 1 for STEPS1 (default 7,000) steps, then stage 2 (identity bases, vertex keypoints,
# sigma / 4: stage2_lr1e-4_warm01_nopool_kp1_kpvert_sharp) for STEPS2 (default 1,000). Two threads, batch 16;
# the stage 1 through ../quad_cpu_restart/run.sh, the stage 2 through ../run_stage2.sh.
# usage: run.sh OUT: resumes what OUT holds; logs OUT.log (stage 1) and OUT_s2.log (stage 2).
out=$1
if ! grep -q "^exit 0" "$out.log" 2>/dev/null; then
  DATA=$(ls -d /work/q23/data/part* | paste -sd, -) STEPS1=${STEPS1:-7000} \
    CONFIG=configs/train/base_lr3e-4_nopool_kp1_step_sharp.json "$(dirname "$0")/../quad_cpu_restart/run.sh" "$out"
  grep -q "^exit 0" "$out.log" || exit 1
fi
THREADS=${THREADS:-2} exec "$(dirname "$0")/../run_stage2.sh" "${out}_s2" "$out/stage1.model.pt" "/work/q23/data/part*" \
  "${STEPS2:-1000}" stage2_lr1e-4_warm01_nopool_kp1_kpvert_sharp 500

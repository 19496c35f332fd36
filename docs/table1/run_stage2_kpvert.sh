#!/bin/bash
# stage 2 (identity bases, keypoint weight 1, stage-1 template vertices as the 3-D keypoints in the full phase too)
# usage: run_stage2_kpvert.sh OUT INIT_MODEL DATA_GLOB STEPS   (one thread; resumes if OUT has a checkpoint)
exec "$(dirname "$0")/run_stage2.sh" "$1" "$2" "$3" "$4" stage2_lr1e-4_warm01_nopool_kp1_kpvert 500

#!/bin/bash
# stage 2 (identity bases, keypoint 1) from the 6000-step keypoint-1 stage 1: 1500 steps, one thread
# (stage 1: /work/q14/kp1x, run_kp1x.sh)
exec "$(dirname "$0")/../run_stage2.sh" /work/q15/kp1x_s2 /work/q14/kp1x/stage1.model.pt "/work/q12/data/part*" 1500 stage2_lr1e-4_warm01_nopool_kp1 750

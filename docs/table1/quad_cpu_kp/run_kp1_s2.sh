#!/bin/bash
# stage 2 (identity bases, keypoint 1) from the keypoint-1 stage 1: 2500 steps, one thread
exec "$(dirname "$0")/../run_stage2.sh" /work/q14/kp1_s2 /work/q14/kp1/stage1.model.pt "/work/q12/data/part*" 2500 stage2_lr1e-4_warm01_nopool_kp1 1250

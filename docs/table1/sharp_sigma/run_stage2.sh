#!/bin/bash
# wait for the sharp4 stage 1 to finish, then its stage 2 (identity bases, vertex keypoints, sigma / 4) with 2 threads
while ! grep -q "^exit 0" /work/q21/sharp4.log 2>/dev/null; do sleep 20; done
THREADS=2 exec "$(dirname "$0")/../run_stage2.sh" /work/q21/s2 /work/q21/sharp4/stage1.model.pt \
  "/work/q17/data/part* /work/q19/pdata/part*" 2000 stage2_lr1e-4_warm01_nopool_kp1_kpvert_sharp 500

#!/bin/bash
# the keypoint-1 stage 1 (seed 0) extended from 3000 to 6000 steps (camera warm-up was the first 600 steps)
# (it resumed a copy of /work/q14/kp1, run_kp1.sh at step 3000, in /work/q14/kp1x)
exec "$(dirname "$0")/run_stage1.sh" /work/q14/kp1x 0 6000

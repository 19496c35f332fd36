#!/bin/bash
# stage 1 with the keypoint weight 1 instead of 5 (reduced CPU scale): quadruped, nopool recipe, seed 0, 3000 steps, one thread
exec "$(dirname "$0")/run_stage1.sh" /work/q14/kp1 0 3000

#!/bin/bash
# the keypoint-1 stage 1 (seed 0) extended from 6000 to 12000 steps
# (it resumes a copy of /work/q14/kp1x, run_kp1x.sh at step 6000, in /work/q16/kp1xx; resumable across sessions)
exec "$(dirname "$0")/run_stage1.sh" /work/q16/kp1xx 0 12000

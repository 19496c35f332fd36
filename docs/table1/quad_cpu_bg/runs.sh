#!/bin/bash
# The seventeenth session's runs: three continuations of /work/q16/kp1xx (the keypoint-1 stage 1 at step 12,000,
# optimiser state kept), two at a time.
set -e
H=$(dirname "$0"); C=/work/main/configs/train/base_lr3e-4_nopool_kp1.json
python $H/fork_ckpt.py /work/q16/kp1xx /work/q17/ctl $C                       # control: same data and weights
python $H/fork_ckpt.py /work/q16/kp1xx /work/q17/kp03 $C keypoint=0.3         # keypoint weight 0.3
python $H/fork_ckpt.py /work/q16/kp1xx /work/q17/bgp $C data=$(ls -d /work/q17/data/part* | paste -sd, -)  # procedural backgrounds
bash $H/run_ft.sh /work/q17/kp03 14000 & DATA=$(ls -d /work/q17/data/part* | paste -sd, -) bash $H/run_ft.sh /work/q17/bgp 16000; wait
bash $H/run_ft.sh /work/q17/ctl 16000

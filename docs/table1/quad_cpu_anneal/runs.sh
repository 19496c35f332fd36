#!/bin/bash
# The eighteenth session's runs (two CPU jobs at a time, one thread each). Forks keep the optimiser state
# (../quad_cpu_bg/fork_ckpt.py); lr= lowers the network's Adam rate from the fork on.
set -e
H=$(dirname "$0"); B=$H/../quad_cpu_bg; C=/work/main/configs/train/base_lr3e-4_nopool_kp1.json
Q=$(ls -d /work/q17/data/part* | paste -sd, -)      # quadruped collections, procedural backgrounds (../quad_cpu_bg/gen.sh)
# quadruped: the 16,000-step procedural-background stage 1 (/work/q17/bgp), its rate lowered in two steps
python $B/fork_ckpt.py /work/q17/bgp /work/q18/bgl1 $C data=$Q lr=1e-4
DATA=$Q bash $B/run_ft.sh /work/q18/bgl1 20000 &
# bird: the fifteenth session's 3,000-step keypoint-1 stage 1 (/work/q15/bird_kp1), on procedural-background collections
bash $H/bgen.sh
Bd=$(ls -d /work/q18/bdata/part* | paste -sd, -)
python $B/fork_ckpt.py /work/q15/bird_kp1 /work/q18/bird_bgp $C data=$Bd
DATA=$Bd bash $B/run_ft.sh /work/q18/bird_bgp 8000 &
wait %1
python $B/fork_ckpt.py /work/q18/bgl1 /work/q18/bgl2 $C data=$Q lr=3e-5
DATA=$Q bash $B/run_ft.sh /work/q18/bgl2 21500
wait

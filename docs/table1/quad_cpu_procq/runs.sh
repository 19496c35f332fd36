#!/bin/bash
# The nineteenth session's runs (this 2-core CPU, one thread each, up to four side by side). Forks keep the optimiser
# state (../quad_cpu_bg/fork_ckpt.py); run_ft.sh resumes the fork to the step count given.
set -e
H=$(dirname "$0"); B=$H/../quad_cpu_bg; C=/work/main/configs/train/base_lr3e-4_nopool_kp1.json
Q=$(ls -d /work/q17/data/part* | paste -sd, -)                            # 14 x 450, ro.me + Quaternius, horse held out
P=$(ls -d /work/q17/data/part* /work/q19/pdata/part* | paste -sd, -)      # the same + 6 x 450 procedural quadrupeds
# stage 2 (identity bases, vertex keypoints, 2,000 steps) from the eighteenth session's bgl2 (21,500 steps)
bash $H/../run_stage2_kpvert.sh /work/q19/s2v /work/q18/bgl2/stage1.model.pt "/work/q17/data/part*" 2000 &
# control: bgl1 (20,000 steps, the last 4,000 at 1e-4) on to 23,000 at 1e-4 on the same data
python $B/fork_ckpt.py /work/q18/bgl1 /work/q19/c23 $C data=$Q lr=1e-4
DATA=$Q bash $B/run_ft.sh /work/q19/c23 23000 &
# the same with the procedural quadrupeds added (gen.sh)
bash $H/gen.sh
python $B/fork_ckpt.py /work/q18/bgl1 /work/q19/pq23 $C data=$P lr=1e-4
DATA=$P bash $B/run_ft.sh /work/q19/pq23 23000 &
# bird: the eighteenth session's 8,000-step bird_bgp on to 10,500 at its rate (3e-4), procedural waders added
bash $H/../bird_cpu_wader/gen.sh
W=$(ls -d /work/q18/bdata/part* /work/q19/wdata/part* | paste -sd, -)
python $B/fork_ckpt.py /work/q18/bird_bgp /work/q19/bw $C data=$W
DATA=$W bash $B/run_ft.sh /work/q19/bw 10500 &
wait
# started at the session's end, to be resumed (run_stage2.sh resumes when OUT has a checkpoint): stage 2 from pq23 and bw
# bash $H/../run_stage2_kpvert.sh /work/q19/pq_s2 /work/q19/pq23/stage1.model.pt "/work/q17/data/part* /work/q19/pdata/part*" 2000
# bash $H/../run_stage2_kpvert.sh /work/q19/bw_s2 /work/q19/bw/stage1.model.pt "/work/q18/bdata/part* /work/q19/wdata/part*" 2000

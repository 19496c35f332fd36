#!/bin/bash
# usage: [DATA=DIR,DIR,...] run_ft.sh OUT STEPS: resume the forked stage-1 run in OUT (made by fork_ckpt.py, config
# OUT.config.json) to STEPS with the keypoint-1 quadruped recipe (seed 0; ../quad_cpu_kp/run_stage1.sh); log OUT.log.
# DATA defaults to the synthetic-background collections /work/q12/data/part100-113.
[ -f "$1/stage1.ckpt.pt" ] || { echo "run_ft.sh: no checkpoint in $1 (make it with fork_ckpt.py)" >&2; exit 2; }
CONFIG=$1.config.json exec "$(dirname "$0")/../quad_cpu_kp/run_stage1.sh" "$1" 0 "$2"

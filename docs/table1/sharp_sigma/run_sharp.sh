#!/bin/bash
# usage: run_sharp.sh OUT CONFIG RESTART_WEIGHTS: the quadruped stage 1 of ../quad_cpu_restart/run.sh (same data and
# flags) with the training config CONFIG; resumes OUT's checkpoint if there is one, else restarts from RESTART_WEIGHTS
CONFIG=$2 exec "$(dirname "$0")/../quad_cpu_restart/run.sh" "$1" "$3"

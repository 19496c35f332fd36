#!/bin/bash
# Twenty-third session: run.sh's stage 2 (1,000 steps) continued to STEPS2 (default 2,000) steps from the weights of
# its checkpoint (FROM: another; --restart-from: fresh Adam, rate ramped over 200 steps), same config and data, two
# threads, through ../run_stage2.sh. usage: run_s2_longer.sh OUT
RESTART_FROM=${FROM:-/work/q23/bs_s2/stage2.ckpt.pt} THREADS=${THREADS:-2} exec "$(dirname "$0")/../run_stage2.sh" \
  "$1" "" "/work/q23/data/part*" "${STEPS2:-2000}" stage2_lr1e-4_warm01_nopool_kp1_kpvert_sharp 500

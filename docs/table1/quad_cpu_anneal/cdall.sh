#!/bin/bash
# usage: cdall.sh NAME MODEL: Chamfer on every image of the quadruped test sets 997 and 998; writes /work/q18/cdall_NAME_99{7,8}.json
PREFIX=cdall TEST_SETS="q997 q998" CHAMFER_EVERY=1 exec /work/main/scripts/eval_test_sets.sh "$1" "$2" /work/q18

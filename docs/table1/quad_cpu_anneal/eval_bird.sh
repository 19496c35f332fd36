#!/bin/bash
# usage: eval_bird.sh NAME MODEL: score a bird model on b997, b998 and bflam995 (300 flamingo images), Chamfer on
# every 4th image; writes /work/q18/eval_NAME_SET.json
TEST_SETS="b997 b998 bflam995" CHAMFER_EVERY=4 exec /work/main/scripts/eval_test_sets.sh "$1" "$2" /work/q18

#!/bin/bash
# Score the nineteenth session's runs (runs.sh) into /work/q19: the quadrupeds on q997 / q998 / q999
# (scripts/eval_test_sets.sh), the bird on b997 / b998 / bflam995 (Chamfer on every 4th image).
S=/work/main/scripts/eval_test_sets.sh
for r in "$@"; do
  case $r in
    s2v) bash $S s2v /work/q19/s2v/stage2.model.pt /work/q19 ;;
    bw) TEST_SETS="b997 b998 bflam995" CHAMFER_EVERY=4 bash $S bw /work/q19/bw/stage1.model.pt /work/q19 ;;
    *) bash $S "$r" "/work/q19/$r/stage1.model.pt" /work/q19 ;;
  esac
done

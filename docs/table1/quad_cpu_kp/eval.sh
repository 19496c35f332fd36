#!/bin/bash
# $1 name, $2 model file: the three test sets, results in /work/q14
exec /work/main/scripts/eval_test_sets.sh "$1" "$2" /work/q14

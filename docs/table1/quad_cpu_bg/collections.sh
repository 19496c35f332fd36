#!/bin/bash
# usage: collections.sh DATA_DIR LOG_PREFIX FIRST LAST ARGS...: `vmr data collection ARGS --seed S --out DATA_DIR/partS`
# for S = FIRST..LAST, one process, one thread; logs LOG_PREFIX_S.log; "fail S" for each that fails, and
# "exit gen" appended to LOG_PREFIX.done at the end.
dir=$1 log=$2 first=$3 last=$4; shift 4
mkdir -p "$(dirname "$log")"
cd /work/main && source .venv/bin/activate
export OMP_NUM_THREADS=1
for s in $(seq "$first" "$last"); do
  python -m vmr data collection "$@" --seed "$s" --out "$dir/part$s" > "${log}_$s.log" 2>&1 || echo "fail $s"
done
echo "exit gen" >> "$log.done"

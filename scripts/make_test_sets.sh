#!/bin/bash
# Write the Table 1 test collections of docs/model_results.md under ${EXP:-/work/exp} (no training run uses
# these seeds), one process each, one thread: quadrupeds q997 / q998 (600 images), q999 (240); birds
# b997 / b998 / b999 the same way; bflam995 (300 images of the held-out flamingo alone).
# Usage: scripts/make_test_sets.sh [SET...]   (default: every set; an existing folder is kept)
set -e
cd "$(dirname "$0")/.." && source .venv/bin/activate
export OMP_NUM_THREADS=1
exp=${EXP:-/work/exp}
quad="--assets ro_me_quadrupeds,quaternius --hold-out horse"
bird="--assets ro_me_birds,procedural_birds --hold-out flamingo"
make() {  # SET ARGS...
  local set=$1; shift
  [ -d "$exp/$set" ] && { echo "$exp/$set exists: kept"; return; }
  python -m vmr data collection "$@" --size 64 --renderer fast --background mixed --out "$exp/$set" 2>&1 | tr '\r' '\n' | tail -n 1
}
for set in ${@:-q997 q998 q999 b997 b998 b999 bflam995}; do
  case $set in
    q997|q998) make $set $quad --n 600 --seed ${set#q} ;;
    q999) make $set $quad --n 240 --seed 999 ;;
    b997|b998) make $set $bird --n 600 --seed ${set#b} ;;
    b999) make $set $bird --n 240 --seed 999 ;;
    bflam995) make $set --assets ro_me/flamingo --hold-out flamingo --n 300 --zbuffer torch --seed 995 ;;
    *) echo "unknown test set $set (q997 q998 q999 b997 b998 b999 bflam995)" >&2; exit 2 ;;
  esac
done

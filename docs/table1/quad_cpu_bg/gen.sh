#!/bin/bash
# The 14 x 450 quadruped training collections of /work/q12/data (seeds 100-113: same animals, frames and cameras)
# drawn again with --background procedural, into /work/q17/data/part100-113 (about 35 s each here).
exec "$(dirname "$0")/collections.sh" /work/q17/data /work/q17/gen 100 113 --assets ro_me_quadrupeds,quaternius \
  --hold-out horse --n 450 --size 64 --renderer fast --zbuffer torch --background procedural

#!/bin/bash
# Nineteenth session: 6 x 450 training images of the eight procedural quadrupeds (procedural/quadruped@1..8,
# the group procedural_quadrupeds), seeds 120-125, procedural backgrounds as /work/q17/data, into /work/q19/pdata.
exec "$(dirname "$0")/../quad_cpu_bg/collections.sh" /work/q19/pdata /work/q19/pgen 120 125 \
  --assets procedural_quadrupeds --n 450 --size 64 --renderer fast --zbuffer torch --background procedural

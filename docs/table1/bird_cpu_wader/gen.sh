#!/bin/bash
# Nineteenth session: 4 x 450 bird training images of the eight procedural waders (procedural/wader@1..8, the group
# procedural_waders), seeds 130-133, procedural backgrounds as /work/q18/bdata, into /work/q19/wdata.
exec "$(dirname "$0")/../quad_cpu_bg/collections.sh" /work/q19/wdata /work/q19/wgen 130 133 \
  --assets procedural_waders --n 450 --size 64 --renderer fast --zbuffer torch --background procedural

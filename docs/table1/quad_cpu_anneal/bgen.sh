#!/bin/bash
# The ninth-session bird collections (docs/table1/bird_cpu_nopool/data.sh), same seeds, with procedural backgrounds.
exec "$(dirname "$0")/../quad_cpu_bg/collections.sh" /work/q18/bdata /work/q18/bgen 100 106 \
  --assets ro_me_birds,procedural_birds --hold-out flamingo --n 600 --size 64 --renderer fast --zbuffer torch --background procedural

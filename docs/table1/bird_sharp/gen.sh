#!/bin/bash
# Twenty-third session: the bird's training collections for a from-scratch CPU run of the sharp recipe:
# 10 x 450 images of ro.me birds, procedural birds and procedural waders (flamingo held out), 64 px, procedural
# backgrounds, seeds 200-209, two processes of one thread, into /work/q23/data.
c="$(dirname "$0")/../quad_cpu_bg/collections.sh"
args="--assets ro_me_birds,procedural_birds,procedural_waders --hold-out flamingo --n 450 --size 64 --renderer fast --zbuffer torch --background procedural"
"$c" /work/q23/data /work/q23/gen 200 204 $args &
"$c" /work/q23/data /work/q23/gen 205 209 $args &
wait

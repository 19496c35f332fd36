#!/bin/bash
# bird stage 1 with keypoint weight 1: the ninth-session bird recipe (docs/table1/bird_cpu_nopool/run1.sh) with the kp1 config
# waits for the quadruped stage 2 to finish (two CPU jobs at most)
while ! grep -q "^exit" /work/q14/kp1_s2.log; do sleep 10; done
cd /work/main && source .venv/bin/activate
DATA=$(ls -d /work/birdcpu/data/part* | paste -sd, -)
export OMP_NUM_THREADS=${THREADS:-1} OMP_WAIT_POLICY=PASSIVE
resume=""; [ -f /work/q15/bird_kp1/stage1.ckpt.pt ] && resume="--resume"
python -m vmr train --data "$DATA" --out /work/q15/bird_kp1 --device cpu --renderer drjit --batch-size 16 \
  --stage1-steps 3000 --uv-size 64,128 --texels-per-side 4 --config configs/train/base_lr3e-4_nopool_kp1.json \
  --save-every 250 --val-every 1000 --template-lr 1e-3 --stages stage1 --seed 0 $resume >> /work/q15/bird_kp1.log 2>&1
echo "exit $?" >> /work/q15/bird_kp1.log

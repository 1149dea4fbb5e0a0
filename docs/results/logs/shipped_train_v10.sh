#!/usr/bin/env bash
# Tenth training round (started 2026-12-13 17:46): round 9 (the default file) fine-tuned
# with hard-example sampling (--hard-fraction 0.5: half of each labeled batch drawn in
# proportion to the frame's last detection loss). Why: on the test set s22, 22 of round 9's
# 32 misses are one volunteer (index 6: a 1.8 x 1.4 mm vein 9.6 mm deep, gain -4.7 dB), and
# the others are thin veins of compressed or partial-contact frames: rare frames whose
# verdict flips, which uniform sampling visits about 3 times in a run.
# Same data, augmentation, detection term and selection as round 9; lr 2e-4 cosine-annealed
# over 4000 iterations; one thread.
# Choice rule, fixed before any figure of this round was read: the kept round-10 model
# replaces round 9 as the default only if, through the engine (int8, primary role),
#   (1) its frame DSC on val2 (data/sim_val2_s23.npz) is higher than round 9's (0.909) and
#       its failure rate + false-positive rate on val2 is lower than round 9's (1.31 % + 4.3 %),
#   (2) it finds at least 4 of the 5 pymust veins (the regression test), and
#   (3) its mean DSC over the three external phantom-probe families is at least round 9's
#       minus 0.02 (round 9: 0.883 / 0.908 / 0.907).
# The six test sets (s22 and the fresh s24-s28, 20 volunteers each) are read after the choice.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz --val data/sim_val2_s23.npz \
  --threads 1 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice --hard-fraction 0.5 \
  --init resources/models/venibot_semi_resnext_unet.safetensors --init-role student \
  --lr-focal 2e-4 --budget 4000 --anneal-iters 4000 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v10/mean_teacher --export runs/shipped_v10/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

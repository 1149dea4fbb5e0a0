#!/usr/bin/env bash
# Fifteenth training round (session 14, 2026-12-14): the next step round 13's section named:
# more filled-lumen data (a second 3000-phantom set, --lumen-fill 0.6, seed 32, beside
# round 13's seed 31) and a longer run (2000 iterations against 1500), judged on a larger
# set of faint pymust veins (pymust_frames_s13_val.npz, 16 frames, and the new
# pymust_frames_s14_val.npz, 40 frames of seed 14, 3 angles: 56 frames together). Round 12
# (the default) trained on with its recipe otherwise, under the simulator's 0.54 mm labels;
# lr 1e-4 cosine over 2000 iterations, one thread (the pymust frames and a cross-validation
# probe run on the other).
# Choice rule, fixed before any figure of this round was read: round 15 replaces round 12
# as the default only if, through the engine (int8, primary role),
#   (1) on the multi-grid validation population (seed 41) its mean DSC is at least round
#       12's - 0.005 and its mean failure + false-positive rate at most round 12's + 0.005,
#   (2) on val2 its frame DSC is at least round 12's - 0.003 and its failure +
#       false-positive rate at most round 12's + 0.005,
#   (3) on the 56 pymust validation frames (seeds 13 and 14) it finds more veins than
#       round 12 and puts no more masks on vein-free frames,
#   (4) it finds at least 4 of the 5 veins of pymust_frames.npz with no mask on its
#       vein-free frame, and
#   (5) its mean DSC over the three external phantom families is at least round 12's - 0.02.
# Test figures (pymust_frames_s12.npz, six test sets, seed-93 grids) are read after the choice.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 1 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init resources/models/venibot_semi_resnext_unet.safetensors --init-role student \
  --lr-focal 1e-4 --budget 2000 --anneal-iters 2000 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v15/mean_teacher --export runs/shipped_v15/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

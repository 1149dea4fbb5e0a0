#!/usr/bin/env bash
# Thirteenth training round (started 2026-12-14 ~03:07, session 13): round 12 (the default file)
# fine-tuned with 3000 more phantoms of which 60 % of the veins have a lumen filled with
# clutter, 5-25 dB under the tissue around it (venibot dataset phantom --lumen-fill 0.6,
# seed 31). Why: on 40 pymust frames with 3 transmit angles (pymust_frames_s12.npz, seed 12)
# round 12 found 7 of 30 veins: their lumens are only ~6 dB darker than the tissue (side
# lobes fill them), while every training vein was anechoic. Otherwise round 12's recipe,
# lr 1e-4 cosine over 1500 iterations, one thread (pymust validation frames are rendered on
# the other).
# Choice rule, fixed before any figure of this round was read: round 13 replaces round 12
# as the default only if, through the engine (int8, primary role),
#   (1) on the multi-grid validation population (seed 41) its mean DSC is at least round
#       12's - 0.005 and its mean failure + false-positive rate at most round 12's + 0.005,
#   (2) on val2 its frame DSC is at least round 12's - 0.003 and its failure +
#       false-positive rate at most round 12's + 0.005,
#   (3) on the pymust validation frames (pymust_frames_s13_val.npz: seed 13, 3 angles) it
#       finds more veins than round 12 and puts no more masks on vein-free frames,
#   (4) it finds at least 4 of the 5 veins of pymust_frames.npz with no mask on its
#       vein-free frame, and
#   (5) its mean DSC over the three external phantom families is at least round 12's - 0.02.
# Test figures (pymust_frames_s12.npz, six test sets, seed-93 grids) are read after the choice.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz \
  --val data/sim_val2_s23.npz --threads 1 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init runs/shipped_v12/venibot_semi_resnext_unet.safetensors --init-role student \
  --lr-focal 1e-4 --budget 1500 --anneal-iters 1500 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v13/mean_teacher --export runs/shipped_v13/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

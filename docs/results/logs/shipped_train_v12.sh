#!/usr/bin/env bash
# Twelfth training round (started 2026-12-14 ~01:35, session 13): round 11 (the default file)
# trained on, longer and at a lower rate, with the multi-grid training set rebuilt by the
# frame sources' own conversion (data/multigrid_train_s40_v2.npz, multigrid_dataset.py: the
# 32 of 150 volunteers whose grid has a side under 70 px are now interpolated, INTER_LINEAR,
# as `venibot segment` and the GUI bring such frames to 70 x 70; round 11 learned them
# enlarged nearest-like by INTER_AREA; the other 118 volunteers are byte-identical).
# Otherwise round 11's recipe (robust augmentation, detection term 0.005, frame-DSC selection
# on val2), lr 1e-4 cosine-annealed over 3000 iterations; one thread (cross-validation run 5
# fold 5 has the other until it ends).
# Choice rule, fixed before any figure of this round was read: the kept round-12 model
# replaces round 11 as the default only if, through the engine (int8, primary role),
#   (1) on the multi-grid validation population (seed 41; multigrid_eval.py) its DSC
#       averaged over the five grids is at least round 11's - 0.005 and its averaged
#       failure + false-positive rate at most round 11's + 0.005,
#   (2) on val2 (data/sim_val2_s23.npz) its frame DSC is at least round 11's - 0.003 and
#       its failure + false-positive rate at most round 11's + 0.005,
#   (3) it is better somewhere: multi-grid mean DSC >= round 11's + 0.005, or val2 frame
#       DSC >= round 11's + 0.005, or val2 failure + false-positive rate <= round 11's - 0.005,
#   (4) it finds at least 4 of the 5 pymust veins with no mask on the vein-free frame, and
#   (5) its mean DSC over the three external phantom families is at least round 11's - 0.02.
# Test figures (six test sets, the seed-93 grids) are read after the choice.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  --val data/sim_val2_s23.npz --threads 1 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init resources/models/venibot_semi_resnext_unet.safetensors --init-role student \
  --lr-focal 1e-4 --budget 3000 --anneal-iters 3000 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v12/mean_teacher --export runs/shipped_v12/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

#!/usr/bin/env bash
# Fourteenth training round (session 14, 2026-12-14): the label rule moved to 0.8 mm
# (relabel_l08.sh: a lumen counts as a vein target from a 21G needle's height, where this
# simulator's lumens turn darker than the tissue beside them; fixed from model-free
# measurements before any network figure under it). Round 12 (the default) trained on with
# round 12's recipe and data, relabeled (the same frames): sim_train_s20_l08, phantom_train_s30
# (its veins are all >= 0.7 mm and darker than their surroundings by construction: unchanged),
# multigrid_train_s40_l08; validation val2_l08. lr 1e-4 cosine over 3000 iterations, 2 threads.
# Choice rule, fixed before any figure of this round or of round 12 under the new labels was
# read: the kept round-14 model replaces round 12 as the default only if, through the engine
# (int8, primary role), everything scored under the 0.8 mm rule,
#   (1) on the multi-grid validation population (seed 41) its mean DSC is at least round 12's
#       - 0.005 and its mean failure + false-positive rate at most round 12's + 0.005,
#   (2) on val2_l08 its frame DSC is at least round 12's - 0.003 and its failure +
#       false-positive rate at most round 12's + 0.005,
#   (3) it is better somewhere: multi-grid mean DSC or val2_l08 frame DSC >= round 12's +
#       0.005, or val2_l08 failure + false-positive rate <= round 12's - 0.005,
#   (4) it finds at least 4 of the 5 pymust veins with no mask on the vein-free frame,
#   (5) its mean DSC over the three external phantom families is at least round 12's - 0.02,
#   (6) on the pymust validation frames (seed 13) it finds at least round 12's veins - 1 and
#       masks no more vein-free frames.
# Test figures (six test sets relabeled, the seed-93 grids, pymust seed 12) are read after.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20_l08.npz data/phantom_train_s30.npz data/multigrid_train_s40_l08.npz \
  --val data/sim_val2_s23_l08.npz --threads 2 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init resources/models/venibot_semi_resnext_unet.safetensors --init-role student \
  --lr-focal 1e-4 --budget 3000 --anneal-iters 3000 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v14/mean_teacher --export runs/shipped_v14/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

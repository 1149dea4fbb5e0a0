#!/usr/bin/env bash
# Eleventh training round (started 2026-12-13 ~23:10, session 12): round 9 (the default file)
# fine-tuned with frames of this simulator rendered on other pixel grids added to its data
# (data/multigrid_train_s40.npz: 150 volunteers x 30 frames, one grid per volunteer, rows
# 48-256, brought to 70 x 70 with INTER_AREA, labeled by the 70 x 70 render of the same
# state; multigrid_dataset.py). Why: on frames rendered on other grids the default loses
# 0.01-0.05 DSC and misses more (native_size_probe_s93.json). Otherwise round 9's recipe
# (robust augmentation, detection term 0.005, frame-DSC selection on val2), lr 2e-4
# cosine-annealed over 2500 iterations; one thread (cross-validation run 5 has the other).
# Choice rule, fixed before any figure of this round was read: the kept round-11 model
# replaces round 9 as the default only if, through the engine (int8, primary role),
#   (1) on the multi-grid validation population (seed 41, 20 volunteers, grids 140x140,
#       256x256, 80x48, 128x96, 200x150, each with its own labels, segmented at its own
#       size; multigrid_eval.py) its DSC averaged over the five grids is at least round 9's
#       + 0.01 and its failure + false-positive rate averaged over them is not higher,
#   (2) on val2 (data/sim_val2_s23.npz) its frame DSC is at least round 9's - 0.005 and its
#       failure + false-positive rate at most round 9's + 0.5 percentage points,
#   (3) it finds at least 4 of the 5 pymust veins with no mask on the vein-free frame, and
#   (4) its mean DSC over the three external phantom families is at least round 9's - 0.02.
# Test figures (six test sets, the seed-93 grids) are read after the choice.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40.npz \
  --val data/sim_val2_s23.npz --threads 1 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init resources/models/venibot_semi_resnext_unet.safetensors --init-role student \
  --lr-focal 2e-4 --budget 2500 --anneal-iters 2500 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v11/mean_teacher --export runs/shipped_v11/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

#!/usr/bin/env bash
# Ninth training round: round 8 (stopped at iteration 470 to free the core) plus domain
# randomisation. Why: on vein phantoms from a second image model
# (docs/results/logs/external_phantom_probe.py) the shipped files found DSC 0.34-0.62 with
# 16-42 % misses, even on plain dark ellipses; they had learned this simulator's look.
# Training pools the simulated set with 3000 generic randomised phantoms
# (venibot dataset phantom, app/imaging/phantom.py: random speckle size, layering, gain,
# vein shape; not the probe's image model). Mean teacher from the round-6 student, robust
# augmentation, --detect-weight 0.005, --select frame_dice on data/sim_val2_s23.npz
# (40 volunteers), lr 2.5e-4 cosine-annealed over the whole run, one thread (cross-validation
# runs on the other core).
# Choice rule for the default file, fixed before any figure of this round was read:
# candidates round 4, round 6, round 9; the one that meets the most of the four targets on
# val2 through the engine (docs/results/logs/val2_choice.py) wins; ties go to the higher mean
# DSC over the three families of the external phantom probe.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V dataset phantom --out data/phantom_train_s30.npz --frames 3000 --seed 30 --no-progress
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz --val data/sim_val2_s23.npz --test data/sim_test_s22.npz \
  --threads 1 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init resources/models/venibot_semi_resnext_unet_robust.safetensors --init-role student \
  --lr-focal 2.5e-4 --budget 4000 --anneal-iters 4000 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v9/mean_teacher --export runs/shipped_v9/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

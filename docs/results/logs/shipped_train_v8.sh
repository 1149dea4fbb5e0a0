#!/usr/bin/env bash
# Eighth training round. Mean teacher from the round-6 student (the opt-in robust file, already
# trained on the current labels), robust augmentation, plus a frame-level detection term
# (--detect-weight 0.005: on the round-6 student a frame with the wrong verdict costs 0.96 in it
# against 0.0012 of focal loss, a right one 0.19; at 0.005 the term's mean roughly equals the
# focal mean). lr 2.5e-4 cosine-annealed over the whole run (a fine-tune of a converged model),
# one thread (cross-validation runs on the other core).
# Validation: data/sim_val2_s23.npz, 40 volunteers (1200 frames), because the 12-volunteer set
# sim_val_s21 proved too small (round 4: 0 % failures there, 3.4 % on test, 0.3 % on val2).
# Kept iteration and role by --select frame_dice (false positives count).
# Choice rule for the default file, fixed before any figure of this round was read: the
# candidate (round 4, round 6, round 8) that meets the most of the four targets on val2 through
# the engine (int8, primary role); ties go to the higher frame DSC on val2.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V dataset simulate --out data/sim_val2_s23.npz --volunteers 40 --frames 30 --labeled 40 --seed 23 --no-progress
$V train --data data/sim_train_s20.npz --val data/sim_val2_s23.npz --test data/sim_test_s22.npz --threads 1 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init resources/models/venibot_semi_resnext_unet_robust.safetensors --init-role student \
  --lr-focal 2.5e-4 --budget 4000 --anneal-iters 4000 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v8/mean_teacher --export runs/shipped_v8/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

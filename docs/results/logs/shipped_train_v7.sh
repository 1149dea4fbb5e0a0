#!/usr/bin/env bash
# Seventh round: the sixth (lr 5e-4 restart) fell from validation DSC 0.90 (round-4 teacher
# on the relabeled validation set) to ~0.83. So: mean teacher from the round-4 teacher at a
# low lr (1e-4, annealed over the whole run), robust augmentation, 1500 iterations.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz --val data/sim_val_s21.npz --test data/sim_test_s22.npz --threads 2 --no-progress \
  --method mean_teacher --augment robust --init runs/shipped_v6/init_round4.safetensors --init-role teacher \
  --lr-focal 1e-4 --budget 1500 --anneal-iters 1500 --eval-every 250 --checkpoint-every 100 \
  --out runs/shipped_v7/mean_teacher --export runs/shipped_v7/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

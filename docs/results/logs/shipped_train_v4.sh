#!/usr/bin/env bash
# Fourth training round: relabeled simulator (lumen labeled where the coupling >= 0.2),
# five times the labeled data (200 labeled + 120 unlabeled volunteers), longer runs.
# Starts from the second-round teacher (the file shipped before this round).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
COMMON="--data data/sim_train_s20.npz --val data/sim_val_s21.npz --test data/sim_test_s22.npz --threads 1 --no-progress"
echo "start $(date -Is)"
$V train $COMMON --method supervised --init runs/shipped_v4/init_round2.safetensors --init-role teacher --switch-iter 0 --budget 6000 --eval-every 500 --checkpoint-every 100 --out runs/shipped_v4/supervised
echo "supervised done $(date -Is)"
$V train $COMMON --method mean_teacher --init runs/shipped_v4/supervised/final.safetensors --budget 2500 --eval-every 250 --checkpoint-every 100 --out runs/shipped_v4/mean_teacher --export runs/shipped_v4/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

#!/usr/bin/env bash
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
COMMON="--data data/sim_train_s10.npz --val data/sim_val_s11.npz --test data/sim_test_s12.npz --threads 1 --no-progress"
echo "start $(date -Is)"
$V train $COMMON --method supervised --init resources/models/venibot_semi_resnext_unet.safetensors --init-role teacher --switch-iter 0 --budget 1500 --eval-every 250 --checkpoint-every 100 --out runs/shipped_v3/supervised
echo "supervised done $(date -Is)"
$V train $COMMON --method mean_teacher --init runs/shipped_v3/supervised/final.safetensors --budget 300 --eval-every 150 --checkpoint-every 100 --out runs/shipped_v3/mean_teacher --export runs/shipped_v3/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

#!/usr/bin/env bash
# Fifth round, a try: mean teacher continued from the fourth-round teacher at a lower
# learning rate (1e-4 instead of 5e-4), to see whether the validation jitter at 5e-4 is
# what holds the DSC back. Shipped only if validation improves.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz --val data/sim_val_s21.npz --test data/sim_test_s22.npz --threads 2 --no-progress \
    --method mean_teacher --init runs/shipped_v4/venibot_semi_resnext_unet.safetensors --init-role teacher \
    --lr-focal 1e-4 --budget 1200 --eval-every 200 --checkpoint-every 100 --out runs/shipped_v5/mean_teacher \
    --export runs/shipped_v5/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

#!/usr/bin/env bash
# Sixth training round: labels only for lumens the probe resolves (full height >= one image
# row + the axial FWHM, 0.54 mm; ProbeGeometry.resolvable_lumen_mm). All datasets regenerated
# with the same seeds. Mean teacher from the round-4 teacher (the file shipped before this
# round), lr 5e-4 cosine-annealed to 5e-6 over the second half (--anneal-iters), with the
# robust augmentation set (--augment robust: gain 0.6-1.5, speckle blur sigma 0-1.2 px on
# half the student's images). A first attempt with the paper's set was stopped at
# iteration 584 (validation at 500: teacher DSC 0.840) when the blur probe showed the
# sensitivity to speckle size.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz --val data/sim_val_s21.npz --test data/sim_test_s22.npz --threads 2 --no-progress \
  --method mean_teacher --augment robust --init runs/shipped_v6/init_round4.safetensors --init-role teacher \
  --budget 8000 --anneal-iters 4000 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v6/mean_teacher --export runs/shipped_v6/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

#!/usr/bin/env bash
# Round 10b (started 2026-12-13 17:53, beside round 10 on the second core, before any
# round-10 figure was read): round 10's recipe (simulator + 3000 generic phantoms, robust
# augmentation, detection term, frame-DSC selection, --hard-fraction 0.5) started from the
# simulator-only file (round 4, its primary role, the teacher) instead of round 9. Why: on
# the six test populations round 4 misses fewer veins of this simulator (1.2 % against
# 2.8 %, pooled) but marks a quarter of the vein-free frames and is blind to frames from
# elsewhere; the phantoms, the detection term and hard sampling may keep its sensitivity
# and remove the rest.
# Choice rule (extends shipped_train_v10.sh's, fixed before any round-10 figure was read):
# each of round 10 and round 10b must pass that script's conditions (1)-(3) against round 9;
# if both pass, the higher val2 frame DSC wins; if neither, round 9 stays the default.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz --val data/sim_val2_s23.npz \
  --threads 1 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice --hard-fraction 0.5 \
  --init resources/models/venibot_semi_resnext_unet_simulator.safetensors --init-role teacher \
  --lr-focal 2e-4 --budget 4000 --anneal-iters 4000 --eval-every 500 --checkpoint-every 100 \
  --out runs/shipped_v10b/mean_teacher --export runs/shipped_v10b/venibot_semi_resnext_unet.safetensors --fp16
echo "mean teacher done $(date -Is)"

#!/usr/bin/env bash
# One centre-view fine-tune round from round 18 (sessions 25: rounds 23 and 24), the body that
# shipped_train_v23.sh and shipped_train_v24.sh share.
#   bash docs/results/logs/centre_view_round.sh RUN_DIR EXPORT_NAME DETECT_WEIGHT BUDGET KEEP_ITERATIONS...
# Round 18's command through centre_view_train.py (field of view "centre"), the filled-lumen
# phantom sets drawn twice, from round 18's student, lr 1e-4 annealed over BUDGET iterations,
# seed 0. A copy of checkpoint.pt is taken each time it is replaced; those of KEEP_ITERATIONS
# become RUN_DIR/mid<N>_raw.safetensors and the rest are deleted; the last iteration is
# RUN_DIR/end_raw.safetensors, the trainer's export RUN_DIR/EXPORT_NAME.safetensors.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=$1 EXPORT=$2 DETECT=$3 BUDGET=$4; shift 4
echo "start $(date -Is)"
mkdir -p "$R/mean_teacher"
cp -n resources/models/venibot_semi_resnext_unet.safetensors "$R/round18.safetensors"
bash $L/keep_checkpoints.sh watch "$R" &
$P $L/centre_view_train.py --data data/sim_train_s20.npz data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress --seed 0 \
  --method mean_teacher --augment robust --detect-weight "$DETECT" --select frame_dice \
  --init "$R/round18.safetensors" --init-role student \
  --lr-focal 1e-4 --budget "$BUDGET" --anneal-iters "$BUDGET" --eval-every 250 --checkpoint-every 100 \
  --out "$R/mean_teacher" --export "$R/$EXPORT.safetensors" --fp16
touch "$R/trained"
wait
echo "trained $(date -Is)"
bash $L/keep_checkpoints.sh extract "$R" "$@"
echo "done $(date -Is)"

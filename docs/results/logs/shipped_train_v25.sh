#!/usr/bin/env bash
# Round 25 (session 27, 2026-12-20): round 18's fine-tune with a second, fresh simulated training
# population in place of the repeat of the first. Written at 16:53, before any figure of round 25.
# Why: errors_by_lumen_height.py on the six test sets (read tonight, round 18, before this round;
# errors_by_height_round18_test.json) puts 34 of round 18's 63 misses on lumens >= 0.8 mm tall,
# above the band where labeled and unlabeled lumens look alike; s22's volunteer 6 holds 23, a
# thin dark slit the network scores 0.05-0.18. In round 18 the one lever that moved the trade's
# frontier rather than sliding along it was weight on the simulator's own frames (drawing
# sim_train_s20 twice). The question here: do more distinct in-domain volunteers, at the same
# mix (sim_train_s20 + sim_train_s50 in place of s20 twice), move it further?
# The idea came from the test sets' misses; the rule below was fixed before any figure of this
# round, and the test sets are read only after the choice.
# Candidates, fixed now: round25 (the trainer's export), mid500, mid1000, end (iteration 1500),
# all full view (the paper's resize, like round 18).
# Choice rule, fixed now: round 24's (round23_choice.py: round 22's five conditions against round
# 18 plus (6) the CI's tests of the default with the candidate in its place); of the candidates
# passing all six, most val2 targets met wins, ties to the higher val2 frame DSC; none: round 18
# stays. Evaluation: VIEW=full bash centre_view_eval.sh runs/shipped_v25 round25 CANDIDATES.
# (Its checkpoint loop, as run, was folded into keep_checkpoints.sh afterwards; same steps.)
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v25
echo "start $(date -Is)"
[ -e data/sim_train_s50.npz ] || $V dataset simulate --out data/sim_train_s50.npz --volunteers 320 --frames 30 --labeled 200 --seed 50 --no-progress
md5sum data/sim_train_s50.npz
echo "simulated $(date -Is)"
mkdir -p "$R/mean_teacher"
cp -n resources/models/venibot_semi_resnext_unet.safetensors "$R/round18.safetensors"
bash $L/keep_checkpoints.sh watch "$R" &
$V train --data data/sim_train_s20.npz data/sim_train_s50.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress --seed 0 \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init "$R/round18.safetensors" --init-role student \
  --lr-focal 1e-4 --budget 1500 --anneal-iters 1500 --eval-every 250 --checkpoint-every 100 \
  --out "$R/mean_teacher" --export "$R/round25_raw.safetensors" --fp16
touch "$R/trained"
wait
echo "trained $(date -Is)"
bash $L/keep_checkpoints.sh extract "$R" 500 1000
cp "$R/mean_teacher/eval_log.csv" $L/shipped_train_v25_eval_log.csv
echo "done $(date -Is)"

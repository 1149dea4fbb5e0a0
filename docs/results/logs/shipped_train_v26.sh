#!/usr/bin/env bash
# Round 26 (session 28, 2026-12-20): round 18's fine-tune with a set of "flat-deep" volunteers
# added. Written at 19:21, before any figure of round 26.
# Why: s22's volunteer 6 holds 23 of round 18's 63 test misses (errors_by_height_round18_test.json,
# read in session 27): a flat lumen two or three pixel rows tall, ~9.6 mm deep just above the
# fascia, under a low gain (-4.7 dB), which the network scores 0.05-0.18. The forearm population
# rarely draws that combination. Round 25 showed that more volunteers drawn from the same population
# do not teach it. The new population "flat-deep" (venibot dataset simulate --population flat-deep,
# Volunteer.flattened_deep: the same volunteers with the vein 7-12 mm deep, flattened to 0.35-0.6
# of its width, 0.4-2 mm above the fascia, gain N(-3, 1.5) dB) makes it common. Its frames are
# labeled by the same rule as all others (lumens under 0.54 mm: no vein), so the set teaches both
# sides of the cut on that look.
# The idea came from a test volunteer; the rule below was fixed before any figure of this round,
# and the test sets are read only after the choice.
# The change: data/sim_train_flatdeep_s51.npz (120 volunteers, seed 51, 90 labeled) added to round
# 18's mix (s20 twice, phantoms, multi-grid, filled-lumen phantoms). Otherwise round 18's command,
# from round 18's student, seed 0, but 750 iterations (rounds 19-25 peaked at iteration 250 and
# fell after; this host takes ~2.5 s a step).
# Candidates, fixed now: round26 (the trainer's export), mid500, end (iteration 750), all full view.
# Choice rule, fixed now: round 25's (round23_choice.py: round 22's five conditions against round
# 18 plus (6) the CI's tests of the default with the candidate in its place); of the candidates
# passing all six, most val2 targets met wins, ties to the higher val2 frame DSC; none: round 18
# stays. Evaluation: VIEW=full bash centre_view_eval.sh runs/shipped_v26 round26 round26 mid500 end.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
L=docs/results/logs
R=runs/shipped_v26
D=data/sim_train_flatdeep_s51.npz
echo "start $(date -Is)"
[ -e $D ] || $V dataset simulate --out $D --population flat-deep --volunteers 120 --frames 30 --labeled 90 --seed 51 --no-progress
md5sum $D
echo "simulated $(date -Is)"
mkdir -p "$R/mean_teacher"
cp -n resources/models/venibot_semi_resnext_unet.safetensors "$R/round18.safetensors"
bash $L/keep_checkpoints.sh watch "$R" &
$V train --data data/sim_train_s20.npz data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz $D \
  --val data/sim_val2_s23.npz --threads 2 --no-progress --seed 0 \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init "$R/round18.safetensors" --init-role student \
  --lr-focal 1e-4 --budget 750 --anneal-iters 750 --eval-every 250 --checkpoint-every 100 \
  --out "$R/mean_teacher" --export "$R/round26_raw.safetensors" --fp16
touch "$R/trained"
wait
echo "trained $(date -Is)"
bash $L/keep_checkpoints.sh extract "$R" 500
cp "$R/mean_teacher/eval_log.csv" $L/shipped_train_v26_eval_log.csv
echo "done $(date -Is)"

#!/usr/bin/env bash
# Twentieth training round (session 23, 2026-12-20): round 18 run again with another seed.
# Written at 00:30, after round 19's choice (round 18 stayed) and before any figure of this round.
# Why: round 18 is one run. Its validation curve peaked at iteration 750 and fell back, and
# round 19 (a low-lr pass from round 18, the same seed and so the same draw of frames) peaked
# at the same iteration; whether round 18's gain over round 17 is its recipe's or its draw's
# is open. Round 18's command exactly (from round 17, its student; lr 1e-4 annealed over 2000
# iterations; the simulator's frames drawn twice), with --seed 1 instead of the default 0.
# Candidates, fixed now: round20 (the trainer's export), end (iteration 2000), wise25 (a
# quarter of the way from round 17 to end).
# Choice rule, fixed now: round 19's (round19_choice.py: against round 18, aimed at the
# in-domain targets; val2 frame DSC must rise). Read after the choice whatever it is: the six
# test sets, pymust test (seed 12), the seed-93 grids and contrast_size_sweep.py for round 18,
# round20 and end: the replication.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v20
echo "start $(date -Is)"
mkdir -p $R && cp -n runs/shipped_v18/round17.safetensors $R/round17.safetensors
cp -n runs/shipped_v18/round18.safetensors $R/round18.safetensors
$V train --data data/sim_train_s20.npz data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress --seed 1 \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init $R/round17.safetensors --init-role student \
  --lr-focal 1e-4 --budget 2000 --anneal-iters 2000 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/round20.safetensors --fp16
echo "mean teacher done $(date -Is)"
$P $L/checkpoint_weights.py $R/mean_teacher/checkpoint.pt $R/end.safetensors
$P $L/wiseft.py $R/round17.safetensors $R/end.safetensors 0.25 $R/wise25.safetensors
echo "candidates written $(date -Is)"

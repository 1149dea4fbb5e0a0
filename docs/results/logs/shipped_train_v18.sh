#!/usr/bin/env bash
# Eighteenth training round (session 22, 2026-12-19): round 17's fine-tune with the simulator's
# own training frames weighted twice. Written at 22:50, before any figure of this round.
# Why: rounds 13, 15, 16 and 17 all found the same trade: the filled-lumen fine-tune finds more
# faint veins of other image models and misses more of this simulator's thin veins, and each
# rule took only part of the way (round 17: a quarter). The trainer pools its --data files by
# concatenation, so naming sim_train_s20.npz twice doubles how often its frames are drawn;
# whether that keeps the simulator's thin veins while the phantoms still teach filled lumens is
# the question. Same command as round 17 otherwise, from round 17 (the default, its student),
# 2000 iterations.
# Candidates, fixed now: round18 (the trainer's export), end (iteration 2000), wise25, wise50,
# wise75 between round 17 and end.
# Choice rule, fixed now: round 17's rule with round 17 as the incumbent (round16_choice.py with
# INCUMBENT=round17): the five conditions of round13_choice against round 17; of the candidates
# passing all five, most pymust validation veins wins (ties: val2 frame DSC); none: round 17
# stays the default. Read after the choice: the six test sets, pymust test (seed 12), the
# seed-93 grids and contrast_size_sweep.py for round 17, the chosen file and end.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v18
echo "start $(date -Is)"
mkdir -p $R && cp -n resources/models/venibot_semi_resnext_unet.safetensors $R/round17.safetensors
$V train --data data/sim_train_s20.npz data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init $R/round17.safetensors --init-role student \
  --lr-focal 1e-4 --budget 2000 --anneal-iters 2000 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/round18.safetensors --fp16
echo "mean teacher done $(date -Is)"
$P $L/checkpoint_weights.py $R/mean_teacher/checkpoint.pt $R/end.safetensors
for a in 25 50 75; do
  $P $L/wiseft.py $R/round17.safetensors $R/end.safetensors 0.$a $R/wise$a.safetensors
done
echo "candidates written $(date -Is)"

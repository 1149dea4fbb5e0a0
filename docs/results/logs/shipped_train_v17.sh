#!/usr/bin/env bash
# Seventeenth training round (session 22, 2026-12-19): round 16's fine-tune, run further.
# Written at 21:25, before any figure of this round and before any training of it.
# Why: a probe written this session (contrast_size_sweep.py, read on round 16 only) shows
# round 16 finding 32 of 92 filled-lumen phantoms at -10 … -5 dB fill and 48 of 63 at
# -15 … -10 dB, a family it was fine-tuned on (phantom_train_s31/32_fill), and no plain-speckle
# lumen 6 dB or less under the tissue (0 of 64, 140 x 140 frames); round 16 is halfway in
# weight space between round 12 and a 1000-iteration fine-tune (round-16 record). This
# machine (AMD EPYC with AVX-512 VNNI/BF16) trains about twice as fast as session 15's, so the
# same recipe runs 2000 iterations, from round 16 (its student) instead of round 12.
# Command: round 16's (same data, validation, loss, augmentation, selection, lr 1e-4, cosine
# over the whole run), --init round 16, --budget 2000 --anneal-iters 2000.
# Candidates, fixed now:
#   round17     the trainer's export (best validated by val2 frame DSC)
#   end         the models of the last iteration (2000)
#   wise25, wise50, wise75   a = 0.25, 0.5, 0.75 between round 16 and `end` (wiseft.py)
# Choice rule, fixed now: round 16's rule with round 16 as the incumbent (round16_choice.py
# with INCUMBENT=round16): each candidate held to the five conditions of round13_choice
# against round 16 (multi-grid validation seed 41; val2 frame DSC >= round 16's - 0.003 and
# failures + FP <= + 0.005; more pymust validation veins found and no more vein-free masks;
# pymust six frames >= 4 of 5 and no mask on the vein-free one; external phantoms mean DSC
# >= round 16's - 0.02). Of those passing, most pymust validation veins wins (ties: val2
# frame DSC); none: round 16 stays the default. Read after the choice (round 16 and the
# chosen file, and `end` for the record): pymust test frames (seed 12), the six test sets,
# the seed-93 grids, and contrast_size_sweep.py.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v17
R16=resources/models/venibot_semi_resnext_unet.safetensors
echo "start $(date -Is)"
mkdir -p $R && cp -n $R16 $R/round16.safetensors
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init $R/round16.safetensors --init-role student \
  --lr-focal 1e-4 --budget 2000 --anneal-iters 2000 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/round17.safetensors --fp16
echo "mean teacher done $(date -Is)"
$P $L/checkpoint_weights.py $R/mean_teacher/checkpoint.pt $R/end.safetensors
for a in 25 50 75; do
  $P $L/wiseft.py $R/round16.safetensors $R/end.safetensors 0.$a $R/wise$a.safetensors
done
echo "candidates written $(date -Is)"

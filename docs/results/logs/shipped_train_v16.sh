#!/usr/bin/env bash
# Sixteenth training round (session 15, 2026-12-17): the faint-vein trade of rounds 13 and 15,
# walked in weight space. Round 15 (filled-lumen phantoms) found 21 of 42 faint pymust
# validation veins against round 12's 15 and lost 0.010 val2 frame DSC, failing its rule;
# its weights were lost with runs/ (not in git). Here round 15's recipe is run again (same
# data, command and seed; one thread, so not bit-identical), and the path between round 12
# and where that fine-tuning ends is tried too: weights (1 - a) * round 12 + a * end, role by
# role (wiseft.py; the end = the models of the last iteration, checkpoint_weights.py).
# This session's machine is an AMD EPYC with AVX2 only (no AVX-512, no AMX): a first start
# ran 47 s a step under emulated bf16 and was stopped at iteration 3 (no figure read); bf16
# is now used only where native (app/segmentation/cpu.py), and at ~2.5 s a float32 step on
# two threads the budget is 1000 iterations (cosine over 1000, validation every 250):
# round 15 kept its teacher of iteration 500.
# Candidates, fixed now:
#   round16     the trainer's export (best validated by val2 frame DSC, as round 15's)
#   end         the models of the last iteration (1000)
#   wise25, wise50, wise75   a = 0.25, 0.5, 0.75 between round 12 and `end`
# Choice rule, fixed before any figure of this round was read: each candidate is held to
# round 15's five conditions against round 12 (round13_choice.conditions; through the engine,
# int8, primary role):
#   (1) multi-grid validation (seed 41): mean DSC >= round 12's - 0.005 and mean failure +
#       false-positive rate <= round 12's + 0.005,
#   (2) val2: frame DSC >= round 12's - 0.003 and failure + false-positive rate <= round 12's
#       + 0.005,
#   (3) the 56 pymust validation frames (seeds 13 and 14): more veins found than round 12
#       and no more masks on vein-free frames,
#   (4) pymust_frames.npz: >= 4 of 5 veins and no mask on its vein-free frame,
#   (5) mean DSC over the three external phantom families >= round 12's - 0.02.
# Of the candidates meeting all five, the one finding most pymust validation veins replaces
# round 12 as the default (ties: higher val2 frame DSC); none: round 12 stays
# (round16_choice.py). Test figures (pymust_frames_s12.npz, six test sets, seed-93 grids)
# are read after the choice.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v16
R12=resources/models/venibot_semi_resnext_unet.safetensors
echo "start $(date -Is)"
mkdir -p runs/shipped_v12 && cp -n $R12 runs/shipped_v12/venibot_semi_resnext_unet.safetensors
$V train --data data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init runs/shipped_v12/venibot_semi_resnext_unet.safetensors --init-role student \
  --lr-focal 1e-4 --budget 1000 --anneal-iters 1000 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/round16.safetensors --fp16
echo "mean teacher done $(date -Is)"
$P $L/checkpoint_weights.py $R/mean_teacher/checkpoint.pt $R/end.safetensors
for a in 25 50 75; do
  $P $L/wiseft.py runs/shipped_v12/venibot_semi_resnext_unet.safetensors $R/end.safetensors 0.$a $R/wise$a.safetensors
done
echo "candidates written $(date -Is)"

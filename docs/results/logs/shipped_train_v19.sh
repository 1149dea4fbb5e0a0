#!/usr/bin/env bash
# Nineteenth training round (session 23, 2026-12-19): a low-lr pass from round 18.
# Written at 23:45, before any figure of this round.
# Why: round 18's validation curve (val2, student) peaked at iteration 750, while its lr was
# still near 1e-4, and fell back (0.904 -> 0.873 ... 0.881); its export is that mid-schedule
# snapshot. Whether the peak is a point to refine from, and whether a gentler pass lowers the
# false positives (round 18: 4.1 % against the <= 2 % target) without giving back misses, is
# the question. Round 18's command (simulator frames drawn twice) otherwise, from round 18
# (the default, its student), lr 5e-5 cosine-annealed over all 2000 iterations.
# Candidates, fixed now: round19 (the trainer's export), end (iteration 2000), wise25, wise50,
# wise75 between round 18 and end.
# Choice rule, fixed now (round19_choice.py, aimed at the in-domain targets): a candidate passes
# when, against round 18, (1) multi-grid validation mean DSC >= round 18 - 0.005 and failures +
# FP <= round 18 + 0.005, (2) val2 frame DSC > round 18's (strictly) and failures + FP <= round
# 18's, (3) pymust validation veins found >= round 18's - 1 and no more vein-free frames masked,
# (4) the pymust regression (>= 4 of 5, no vein-free mask), (5) external phantom mean DSC >=
# round 18's - 0.02. Of those passing, the highest val2 frame DSC wins (ties: pymust validation
# veins); none: round 18 stays the default. Read after the choice: the six test sets, pymust test
# (seed 12), the seed-93 grids and contrast_size_sweep.py for round 18, the chosen file and end.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v19
echo "start $(date -Is)"
mkdir -p $R && cp -n resources/models/venibot_semi_resnext_unet.safetensors $R/round18.safetensors
$V train --data data/sim_train_s20.npz data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init $R/round18.safetensors --init-role student \
  --lr-focal 5e-5 --budget 2000 --anneal-iters 2000 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/round19.safetensors --fp16
echo "mean teacher done $(date -Is)"
$P $L/checkpoint_weights.py $R/mean_teacher/checkpoint.pt $R/end.safetensors
for a in 25 50 75; do
  $P $L/wiseft.py $R/round18.safetensors $R/end.safetensors 0.$a $R/wise$a.safetensors
done
echo "candidates written $(date -Is)"

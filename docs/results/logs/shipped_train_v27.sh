#!/usr/bin/env bash
# Round 27 (session 29, 2026-12-20): round 18's fine-tune with the ambiguous simulator frames
# unlabeled. Written at 21:39, before any figure of round 27.
# Why: round 18's test errors crowd at the 0.54 mm label cut (errors_by_height_round18_test.json):
# 15 of its 32 false positives are lumens 0.4-0.54 mm tall, 21 of its 63 misses lumens 0.54-0.7 mm.
# There the image does not tell the two sides apart (imaging-simulator.md, "Labels": lumens
# 0.54-0.66 mm are on average brighter than the tissue beside them, like those just under the cut),
# yet every labeled frame there is hard supervision for one side: the network is taught
# contradictions on one look. This is the "revisit the label rule" lever left untried in session 28,
# in the form that leaves every evaluation label as it is: in the training set s20 only, labeled
# frames whose true lumen is 0.40-0.70 mm tall (one image row around the cut) are moved to the
# unlabeled pool (unlabel_ambiguous.py), where mean teacher uses them for consistency only.
# Validation and test sets keep the simulator's rule.
# The change: data/sim_train_s20_amb.npz in place of both copies of data/sim_train_s20.npz in
# round 18's mix. Otherwise round 26's command (round 18's, from round 18's student, seed 0,
# 750 iterations).
# Candidates, fixed now: round27 (the trainer's export), mid500, end (iteration 750), all full view.
# Choice rule, fixed now: round 25's and 26's (round23_choice.py: round 22's five conditions against
# round 18 plus (6) the CI's tests of the default with the candidate in its place); of the
# candidates passing all six, most val2 targets met wins, ties to the higher val2 frame DSC; none:
# round 18 stays. Evaluation: VIEW=full bash centre_view_eval.sh runs/shipped_v27 round27 round27 mid500 end.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v27
D=data/sim_train_s20_amb.npz
echo "start $(date -Is)"
[ -e $D ] || PYTHONPATH=.:$L $P $L/unlabel_ambiguous.py data/sim_train_s20.npz 20 0.40 0.70 $D
md5sum $D
echo "relabeled $(date -Is)"
mkdir -p "$R/mean_teacher"
cp -n resources/models/venibot_semi_resnext_unet.safetensors "$R/round18.safetensors"
bash $L/keep_checkpoints.sh watch "$R" &
$V train --data $D $D data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress --seed 0 \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init "$R/round18.safetensors" --init-role student \
  --lr-focal 1e-4 --budget 750 --anneal-iters 750 --eval-every 250 --checkpoint-every 100 \
  --out "$R/mean_teacher" --export "$R/round27_raw.safetensors" --fp16
touch "$R/trained"
wait
echo "trained $(date -Is)"
bash $L/keep_checkpoints.sh extract "$R" 500
cp "$R/mean_teacher/eval_log.csv" $L/shipped_train_v27_eval_log.csv
echo "done $(date -Is)"

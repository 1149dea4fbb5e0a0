#!/usr/bin/env bash
# A second replication of round 18 (session 23, 2026-12-20), written at 01:44 before any figure.
# Round 20 (seed 1) did not reproduce round 18 (seed 0); a third seed says how wide the spread
# of this recipe is. Not a candidate: nothing is chosen from it. Round 18's command exactly,
# from round 17, with --seed 2; read: its export on the six test sets and the pymust test set.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
L=docs/results/logs
R=runs/replicate_v18_seed2
echo "start $(date -Is)"
mkdir -p $R && cp -n runs/shipped_v18/round17.safetensors $R/round17.safetensors
$V train --data data/sim_train_s20.npz data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress --seed 2 \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init $R/round17.safetensors --init-role student \
  --lr-focal 1e-4 --budget 2000 --anneal-iters 2000 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/seed2.safetensors --fp16
echo "trained $(date -Is)"
cp $R/mean_teacher/eval_log.csv $L/replicate_v18_seed2_eval_log.csv
$P $L/multi_seed_test.py $L/multi_seed_test_replicate_v18_seed2.json seed2=$R/seed2.safetensors -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_replicate_v18_seed2.json seed2=$R/seed2.safetensors
echo "done $(date -Is)"

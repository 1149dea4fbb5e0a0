#!/usr/bin/env bash
# Session 17, 20:35: the λ2 = 1 / λ2 = 0 mean-teacher ablation (crossval_v7_mt_ablation.sh) on
# fold 4 at 600 semi-supervised iterations instead of 1200, so that it ends inside the session
# (fold 5 took 4201 s at 1200). Same supervised start for both arms (session 16's fresh fold-4
# model), side by side, one thread each. Budget fixed before any fold-4 figure; the reading is
# the same as fold 5's.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods mean_teacher \
  --folds 4 --out runs/crossval_v7_mt --threads 1 --no-progress > docs/results/logs/crossval_v7_mt_fold4.log 2>&1 &
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods mean_teacher --lambda2 0 \
  --folds 4 --out runs/crossval_v7_mt_l0 --threads 1 --no-progress > docs/results/logs/crossval_v7_mt_l0_fold4.log 2>&1 &
wait
echo "done $(date -Is)"

#!/usr/bin/env bash
# Session 31: the second fold trained longer, with crossval_longer_fold2.sh's budgets, data, seed and
# reading: fully supervised 2400 iterations (BCE -> focal at 1200), then mean teacher 1200 iterations
# from that supervised model, validation every 400 iterations.
#
# Fold chosen before any figure: fold 3, the fold where run 5's mean-teacher lead over fully
# supervised was smallest (best role minus supervised: fold 1 +0.200, 2 +0.220, 3 +0.019, 4 +0.091,
# 5 +0.057; docs/results/crossval_v5/crossval_tables.md) and its supervised row the strongest
# (0.851). Fold 2 (session 30) was the fold with the most room for supervised training to catch up;
# fold 3 is the one where the smallest gain would close the lead.
#
# Reading, fixed before any figure (as for fold 2): the lead survives the longer budget on this fold
# if the kept mean-teacher role's test DSC exceeds the 2400-iteration supervised row's with the
# paired bootstrap 95 % range (over test vein frames, misses scored 0) above zero. Both roles are
# reported; the result is recorded beside fold 2's either way.
set -euo pipefail
cd "$(dirname "$0")/../../.."
V=.venv/bin/venibot
echo "start $(date -Is)"
md5sum data/sim_cv_s0.npz
/usr/bin/time -v $V crossval --data data/sim_cv_s0.npz --sup-budget 2400 --budget 1200 \
  --methods mean_teacher --folds 3 --eval-every 400 --out runs/crossval_longer --threads 2 --no-progress
echo "done $(date -Is)"

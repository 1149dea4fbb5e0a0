#!/usr/bin/env bash
# The remaining folds trained longer (fold K, the argument), with crossval_longer_fold2.sh's and
# _fold3.sh's budgets, data, seed and reading: fully supervised 2400 iterations (BCE -> focal at
# 1200), then mean teacher 1200 iterations from it, validation every 400 iterations.
#
# Order, fixed in session 31 before any figure of these folds: run 5's mean-teacher lead over fully
# supervised, smallest first (fold 3 +0.019, done in session 31; then fold 5 +0.057, fold 4 +0.091,
# fold 1 +0.200; fold 2 was session 30's). Session 31 started fold 5 with about an hour left; the
# command resumes (finished rows skipped, an unfinished training continues from its checkpoint),
# so a later session reruns this script with the same K to finish it.
#
# Reading (as for folds 2 and 3): the lead survives the longer budget on the fold if the kept
# mean-teacher role's test DSC exceeds the 2400-iteration supervised row's with the paired bootstrap
# 95 % range (over test vein frames, misses scored 0) above zero
# (crossval_longer_report.py K).
set -euo pipefail
cd "$(dirname "$0")/../../.."
K=${1:?fold}
V=.venv/bin/venibot
echo "start $(date -Is) fold $K"
md5sum data/sim_cv_s0.npz
/usr/bin/time -v $V crossval --data data/sim_cv_s0.npz --sup-budget 2400 --budget 1200 \
  --methods mean_teacher --folds "$K" --eval-every 400 --out runs/crossval_longer --threads 2 --no-progress
echo "done $(date -Is) fold $K"

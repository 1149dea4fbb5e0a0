#!/usr/bin/env bash
# Session 17, 19:19: does the mean teacher's lead come from the unlabeled frames, or from the
# 1200 extra labeled iterations (and the EMA teacher) it gets on top of the supervised model?
# The same mean-teacher run twice from the same supervised model (session 16's fresh fold-4/5
# models, copied from runs/crossval_v6_pi_const with only their supervised row), side by side,
# one thread each:
#   λ2 = 1 (the paper's loss)  and  λ2 = 0 (every other part kept: the unlabeled batch through
#   the student, EMA teacher, selection of the better of teacher/student; only the consistency
#   term is gone). Fold 5 first (mean teacher's smallest lead in run 5), then fold 4.
# Fixed before any figure: the reading is the test DSC / failures of each arm's rows (student
# and teacher) against the supervised row of the same fold.
# Fold 5 was started at 19:19 by this loop with the flag then named --semi-weight; the flag was
# renamed --lambda2 (as in `venibot train`) at 19:27, the loop stopped and its two fold-5
# processes left running (same setting, same code path). Fold 4 was queued behind them and
# dropped at 19:36: at ~3.6 s a step on one thread each it would have ended after the session.
# To run it: FOLDS=4 bash docs/results/logs/crossval_v7_mt_ablation.sh
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
for k in ${FOLDS:-5 4}; do
  $V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 1200 --methods mean_teacher \
    --folds $k --out runs/crossval_v7_mt --threads 1 --no-progress > docs/results/logs/crossval_v7_mt_fold$k.log 2>&1 &
  $V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 1200 --methods mean_teacher --lambda2 0 \
    --folds $k --out runs/crossval_v7_mt_l0 --threads 1 --no-progress > docs/results/logs/crossval_v7_mt_l0_fold$k.log 2>&1 &
  wait
  echo "fold $k done $(date -Is)"
done
echo "done $(date -Is)"

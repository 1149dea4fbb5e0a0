#!/usr/bin/env bash
# Session 18: the λ2 = 1 / λ2 = 0 mean-teacher ablation (crossval_v7_mt_ablation.sh) on fold K
# (the argument), at fold 4's budget (600 semi-supervised iterations), so that it ends inside
# the session. Fold 3 ran first (21:42, the same steps as crossval_v7_mt_ablation_fold3.sh),
# fold 2 queued behind it at 21:48, before any fold-3 figure. This checkout has no fold-K
# supervised model, so one is trained first with the CLI's own schedule (1200 iterations,
# seed 0, two threads) in a scratch folder whose only use is that model: runs/crossval_v7_supK
# runs the mean teacher for one iteration to get there (the CLI always runs a semi-supervised
# method after the supervised row); that folder's mean-teacher rows are discarded. Its
# supervised folder is then copied into both arms, which resume it (no retraining) and run
# side by side, one thread each.
# Fixed before any figure of folds 3 and 2: the reading is the same as folds 5 and 4 — each
# arm's test DSC / failures (student, teacher, the kept role) against the supervised row of the
# same fold, paired over the fold's vein frames (crossval_v7_ablation_report.py).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
K=${1:?fold}
md5sum data/sim_cv_s0.npz
echo "start $(date -Is)"
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 1 --methods mean_teacher \
  --folds $K --out runs/crossval_v7_sup$K --threads 2 --no-progress > docs/results/logs/crossval_v7_sup_fold$K.log 2>&1
echo "supervised done $(date -Is)"
for a in mt mt_l0; do
  mkdir -p runs/crossval_v7_$a/fold$K
  cp -r runs/crossval_v7_sup$K/fold$K/supervised runs/crossval_v7_$a/fold$K/
done
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods mean_teacher \
  --folds $K --out runs/crossval_v7_mt --threads 1 --no-progress > docs/results/logs/crossval_v7_mt_fold$K.log 2>&1 &
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods mean_teacher --lambda2 0 \
  --folds $K --out runs/crossval_v7_mt_l0 --threads 1 --no-progress > docs/results/logs/crossval_v7_mt_l0_fold$K.log 2>&1 &
wait
echo "done $(date -Is)"
# Session 19 (2026-12-18): runs/ was lost with session 18's machine before fold 2's arms ended,
# so fold 2 ran again from the start at 15:04 (`bash crossval_v7_mt_ablation_foldk.sh 2`), and
# fold 1 was queued behind it at 15:07, before any fold-2 figure, so that all five folds are
# ablated: a waiter on fold 2's PID, then `bash crossval_v7_mt_ablation_foldk.sh 1`.
# 15:42: fold 1's waiter cancelled, before any fold-2 arm figure (only fold 2's supervised row,
# 0.7292, equal to session 18's). This machine ran at about half session 18's speed (supervised
# 32 min against 16; arms 5.8 s a step against 3.1), so fold 2's arms end about 16:37 and fold 1
# could not end inside the session. Fold 1 stays un-ablated.
# Session 20 (2026-12-18 17:2x): fold 1 run (`bash crossval_v7_mt_ablation_foldk.sh 1`), the
# same steps and reading as above, fixed before any fold-1 figure.
# Fold 1 ran 17:19–19:14 (supervised 2561 s, arms 4162 / 4114 s); all five folds are now ablated.

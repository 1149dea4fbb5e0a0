#!/usr/bin/env bash
# Session 21 (2026-12-19): the λ2 = 1 / λ2 = 0 mean-teacher ablation at the full budget of
# run 5 (1200 semi-supervised iterations), on fold K (the argument). Sessions 17-20 ablated
# fold 5 at 1200 and folds 4, 3, 2, 1 at 600 (all a CPU session allowed then): at 600 the term
# bought +0.003 on average, so whether it pays only at the full budget was left open. This
# machine (AMD EPYC with AVX-512 VNNI/BF16, two cores) trains about twice as fast as session
# 20's, so one fold fits: fold 4, the next in the order the folds were ablated (5, 4, 3, 2, 1),
# chosen before any figure of this run.
# Steps as crossval_v7_mt_ablation_foldk.sh: a supervised model (1200 iterations, the CLI's
# schedule, seed 0, two threads) in a scratch folder, copied into both arms, which resume it
# and run side by side, one thread each, now with --budget 1200.
# Note: data/sim_cv_s0.npz regenerated on this machine has md5 0facd9a0... (session 20's:
# 7907f6a8...); frames, masks, labels and volunteers of the two are not compared (the old file
# is gone), so this fold's supervised start is this run's own; the two arms share it.
# Reading, fixed before any figure: as folds 5-1 — each arm's test DSC / failures (student,
# teacher, the kept role) against the supervised row of the same fold, paired over the fold's
# vein frames (crossval_v7_ablation_report.py).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
K=${1:?fold}
R=runs/crossval_v7_1200
L=docs/results/logs
md5sum data/sim_cv_s0.npz
echo "start $(date -Is)"
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 1 --methods mean_teacher \
  --folds $K --out ${R}_sup$K --threads 2 --no-progress > $L/crossval_v7_1200_sup_fold$K.log 2>&1
echo "supervised done $(date -Is)"
for a in mt mt_l0; do
  mkdir -p ${R}_$a/fold$K
  cp -r ${R}_sup$K/fold$K/supervised ${R}_$a/fold$K/
done
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 1200 --methods mean_teacher \
  --folds $K --out ${R}_mt --threads 1 --no-progress > $L/crossval_v7_1200_mt_fold$K.log 2>&1 &
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 1200 --methods mean_teacher --lambda2 0 \
  --folds $K --out ${R}_mt_l0 --threads 1 --no-progress > $L/crossval_v7_1200_mt_l0_fold$K.log 2>&1 &
wait
echo "done $(date -Is)"
# 18:58, before any figure of fold 4: at 0.37 s a supervised step, a fold takes ~40 min here, so
# folds 3 and then 2 were queued behind fold 4 (a waiter on its PID; same steps and reading).
# Fold 2 is cancelled, before any of its figures, if it cannot end by 21:00.
# 19:19, before any figure of folds 4, 3 or 2: fold 4's arms run at ~1.2 s a step (34 min), so
# fold 3 ends ~20:35 and fold 2 could not end by 21:00: fold 2 cancelled (the waiter now runs
# fold 3 only).
# 20:37, after folds 4 and 3 (their figures read), before any figure of fold 2 at 1200: the
# session had ~65 min left and a fold takes ~42 min here, so fold 2 was started after all
# (`bash crossval_v7_mt_ablation_1200.sh 2`), the same steps and reading. Fold 2 is the fold
# where the term cost DSC at 600 iterations.
# Session 22, 2026-12-19 21:18, before any figure of fold 1 at 1200: fold 1, the last fold not
# ablated at the full budget, run with the same steps and reading
# (`bash crossval_v7_mt_ablation_1200.sh 1`); the session has 180 min and a fold takes ~42 min.

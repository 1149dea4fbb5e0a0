#!/usr/bin/env bash
# Fold K trained longer with another training seed (session 34): crossval_longer_foldk.sh's budgets,
# data and reading, with --seed SEED and its own working folder (runs/crossval_longer_seed<SEED>).
#
# Why: sessions 30-33 ran each fold once (seed 0). Mean teacher's lead over the 2400-iteration
# supervised row survived on folds 2, 3 and 5 and not on 4 and 1; on fold 1 it reversed (-0.008).
# With one seed per fold, the spread between training runs is unknown, so the per-fold verdict may
# be seed noise. This run repeats fold 1, the reversal, with seed 1.
#
# Reading, fixed in session 34 before any figure of this run:
#  (a) as for every fold: the lead survives at this seed if the kept mean-teacher role's test DSC
#      exceeds the seed's own supervised row with the paired bootstrap 95 % range above zero
#      (crossval_longer_report.py K --seed SEED);
#  (b) the seed spread: each row's test DSC at seed 1 minus seed 0 is reported beside it. If (a)
#      gives the other verdict than seed 0, the fold-1 verdict is called seed-dependent, not a
#      reversal; if the same, the reversal is called replicated (at two seeds).
# Fold 1 at seed 1 gave (a) survives, (b) seed-dependent (crossval.md, session 34). Session 34 then
# started fold 4 with seed 1 (`crossval_longer_seed.sh 4 1`), the other fold whose lead did not
# survive at seed 0 (+0.023, 95 % -0.007 ... +0.063), with the same two readings. It needs about
# 95 minutes of two idle cores; the command resumes from its checkpoints, so a later session
# reruns the same line to finish it.
# Session 35 finished fold 4 and then starts fold 3 with seed 1 (`crossval_longer_seed.sh 3 1`),
# the fold whose lead survived at seed 0 by the smallest margin (+0.059, 95 % +0.034 ... +0.091),
# so that one "yes" is also tried at a second seed. Readings as above: (a) unchanged; (b) if (a)
# gives "no", fold 3's verdict is called seed-dependent; if "yes", replicated (at two seeds).
# Fixed before any figure of fold 4 at seed 1 had been read.
# Session 36 starts fold 2 with seed 1 (`crossval_longer_seed.sh 2 1`), one of the two folds with
# the largest lead at seed 0 (+0.173), so that a large "yes" is also tried at a second seed.
# Readings as above: (a) unchanged; (b) if (a) gives "no", fold 2's verdict is called
# seed-dependent; if "yes", replicated (at two seeds). Fixed before any figure of this run.
# Fold 2 ended 15:42; then fold 5 with seed 1 (`crossval_longer_seed.sh 5 1`), the other fold
# with the largest lead at seed 0 (+0.185), with the same readings; fixed before any figure of
# fold 2 or fold 5 at seed 1 had been read.
# After fold 5 and the baselines (crossval_longer_baselines.sh 2 1, 5 1): fold 1 with a third
# seed (`crossval_longer_seed.sh 1 2`, then `crossval_longer_baselines.sh 1 2`), the fold whose
# verdict turned with the seed (seed 0 "no", seed 1 "yes"). Readings: (a) unchanged; (b) with
# three seeds, fold 1's verdict is the majority of the three (a) verdicts, said with the count
# (2 of 3); (c) of crossval_longer_baselines.sh for its six rows. Fixed before any figure of it.
# Data on this host: `venibot dataset simulate` gives md5 0facd9a0 here (numpy 2.4.6, OpenCV
# 5.1), not session 30's 7907f6a8: masks, centroids and labels are byte-identical across the
# numpy/OpenCV versions tried, while 1.6 % of frame pixels differ (mean |diff| 0.02 grey levels).
set -euo pipefail
cd "$(dirname "$0")/../../.."
K=${1:?fold}
SEED=${2:?seed}
V=.venv/bin/venibot
echo "start $(date -Is) fold $K seed $SEED"
md5sum data/sim_cv_s0.npz
/usr/bin/time -v $V crossval --data data/sim_cv_s0.npz --sup-budget 2400 --budget 1200 \
  --methods mean_teacher --folds "$K" --eval-every 400 --out "runs/crossval_longer_seed$SEED" \
  --seed "$SEED" --threads 2 --no-progress
echo "done $(date -Is) fold $K seed $SEED"

#!/usr/bin/env bash
# Session 39, second part (written at 23:10, while crossval_s39.sh ran fold 3 and before any figure
# of it): all six rows at the longer budget on folds 1 and 4 at seed 1 too, so that every fold has
# all six rows at TWO seeds (1 and 2), each from one training run per row.
#
# Why: this AVX-512 host trains about five times faster per step than sessions 33-35's AVX2 host,
# so the seed-1 supervised and mean-teacher models of folds 1 and 4 (not on this machine) can be
# retrained within the session and the baselines run on top of them.
#
# Readings, fixed before any figure of these runs (and of fold 3 at seed 1):
#  (f) and (c) of crossval_s39.sh, for folds 1 and 4 at seed 1; the recorded seed-1 figures to
#      reproduce (crossval.md, "Fold 1 / Fold 4 with a second seed"): fold 1 supervised 0.700, kept
#      teacher 0.758; fold 4 supervised 0.843, kept teacher 0.859 (that run was resumed from a
#      checkpoint, so it need not be reproduced exactly);
#  (h) crossval_longer_six_rows_pooled.py 1:1 2:1 3:1 4:1 5:1 --out
#      docs/results/crossval_longer/six_rows_pooled_seed1.json: reading (e)'s rule on the pool of the
#      five folds at seed 1. The ordering is said to replicate if (h) and (e) (seed 2) give the same
#      verdict; otherwise both are reported and neither is called the result.
# Runs after crossval_s39.sh has finished (waits for its "all done").
set -euo pipefail
cd "$(dirname "$0")/../../.."
L=docs/results/logs
while ! grep -q "all done" /tmp/crossval_s39.out 2>/dev/null; do sleep 30; done
for K in 1 4; do
  bash $L/crossval_longer_seed.sh "$K" 1 > "$L/crossval_longer_fold${K}_seed1_s39.log" 2>&1
  bash $L/crossval_longer_baselines.sh "$K" 1 > "$L/crossval_longer_baselines_fold${K}_seed1.log" 2>&1
done
echo "all done $(date -Is)"

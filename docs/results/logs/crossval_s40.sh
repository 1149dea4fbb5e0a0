#!/usr/bin/env bash
# Session 40: the rest of crossval_s39b.sh's plan, which session 39 stopped after fold 1 for time.
# Fold 4 at seed 1, all six rows at the longer budget, then the seed-1 pool of all five folds.
# Readings are crossval_s39b.sh's, unchanged and fixed in session 39 before any figure of fold 4:
#  (f) and (c) for fold 4 at seed 1 (recorded seed-1 figures to reproduce: supervised 0.843, kept
#      teacher 0.859, from a resumed run);
#  (h) the seed-1 pool of folds 1-5 (crossval_longer_six_rows_pooled.py), read beside seed 2's (e).
set -euo pipefail
cd "$(dirname "$0")/../../.."
L=docs/results/logs
bash $L/crossval_longer_seed.sh 4 1 > "$L/crossval_longer_fold4_seed1_s40.log" 2>&1
bash $L/crossval_longer_baselines.sh 4 1 > "$L/crossval_longer_baselines_fold4_seed1.log" 2>&1
echo "all done $(date -Is)"

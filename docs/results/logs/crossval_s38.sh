#!/usr/bin/env bash
# Session 38: the three baselines at the longer budget on folds 2 and 5 at seed 2, so that all six
# rows exist at ONE seed (seed 2) on every fold.
#
# Why: session 37 left six rows on every fold, but at mixed seeds (folds 2 and 5 at seed 1; folds 1,
# 3 and 4 at seed 2), so the pooled six-row table (six_rows_pooled.json) mixed training runs of two
# seeds. Mean teacher at seed 2 already exists on folds 2 and 5 (crossval_s37b.sh); this adds the
# baselines on top of the same seed-2 supervised models (reused, not retrained).
#
# Readings, fixed in session 38 before any figure of these runs:
#  (c) crossval_longer_baselines.sh's, for the six rows of folds 2 and 5 at seed 2;
#  (e) crossval_longer_six_rows_pooled.py 1:2 2:2 3:2 4:2 5:2 --out
#      docs/results/crossval_longer/six_rows_pooled_seed2.json: reading (d)'s rule on the pool of the
#      five folds at one seed. Session 37's mixed-seed pool (six_rows_pooled.json) stays as it was;
#      where the two pools disagree, both are reported, and the seed-2 pool is the one that holds a
#      single training run per fold AND one seed throughout.
# About 20-35 minutes a fold on this AVX-512 host with both cores; resumes from checkpoints if rerun.
set -euo pipefail
cd "$(dirname "$0")/../../.."
L=docs/results/logs
for K in 2 5; do
  bash $L/crossval_longer_baselines.sh "$K" 2 > "$L/crossval_longer_baselines_fold${K}_seed2.log" 2>&1
done
echo "all done $(date -Is)"

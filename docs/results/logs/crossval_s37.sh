#!/usr/bin/env bash
# Session 37: folds 3 and 4 with a third training seed (seed 2), each followed by the three
# baselines at the same budget, so that every fold has the six rows at the longer budget.
#
# Why: session 36 ran the baselines at the longer budget on folds 1, 2 and 5 only; folds 3 and 4
# had two seeds each (0 and 1, sessions 30-35, on another host and data rendering) and no baseline
# rows at this budget. A fresh seed rather than a rerun of seed 1 keeps the earlier seed-1 records
# (fold3_seed1.json, fold4_seed1.json) intact and gives both folds three seeds, as fold 1 has.
#
# Readings, fixed in session 37 before any figure of these runs (as for fold 1 at seed 2):
#  (a) crossval_longer_seed.sh's: the lead survives at seed 2 if the kept mean-teacher role beats
#      seed 2's supervised row with the paired bootstrap 95 % range above zero;
#  (b) with three seeds, the fold's verdict is the majority of its three (a) verdicts, said with
#      the count (fold 3: seeds 0 and 1 "lead"; fold 4: seeds 0 and 1 "no lead");
#  (c) crossval_longer_baselines.sh's, for the six rows at seed 2.
# Order: fold 3 (mean teacher, then baselines), then fold 4. About 48 minutes a fold on this
# AVX-512 host with both cores; each step resumes from its checkpoints if rerun.
set -euo pipefail
cd "$(dirname "$0")/../../.."
L=docs/results/logs
for K in 3 4; do
  bash $L/crossval_longer_seed.sh "$K" 2 > "$L/crossval_longer_fold${K}_seed2.log" 2>&1
  bash $L/crossval_longer_baselines.sh "$K" 2 > "$L/crossval_longer_baselines_fold${K}_seed2.log" 2>&1
done
echo "all done $(date -Is)"

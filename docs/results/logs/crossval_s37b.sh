#!/usr/bin/env bash
# Session 37, second part: folds 2 and 5 with a third training seed (seed 2), mean teacher only,
# so that every fold has three seeds at twice the supervised budget.
#
# Why: after crossval_s37.sh, folds 1, 3 and 4 have three seeds and folds 2 and 5 two (seeds 0
# and 1, both "lead"). Queued behind crossval_s37.sh; the baselines are not rerun (every fold has
# its six rows at one seed).
#
# Readings, fixed in session 37 before any figure of these runs:
#  (a) crossval_longer_seed.sh's: the lead survives at seed 2 if the kept mean-teacher role beats
#      seed 2's supervised row with the paired bootstrap 95 % range above zero;
#  (b) with three seeds, the fold's verdict is the majority of its three (a) verdicts, said with
#      the count.
# Order: fold 2, then fold 5, about 20 minutes each on this host with both cores.
set -euo pipefail
cd "$(dirname "$0")/../../.."
L=docs/results/logs
while pgrep -f "crossval_s37.sh" > /dev/null; do sleep 10; done  # wait for the first part
for K in 2 5; do
  bash $L/crossval_longer_seed.sh "$K" 2 > "$L/crossval_longer_fold${K}_seed2.log" 2>&1
done
echo "all done $(date -Is)"

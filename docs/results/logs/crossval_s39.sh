#!/usr/bin/env bash
# Session 39: all six rows at the longer budget on fold 3 at seed 1.
#
# Why: at seed 2 the paper's ordering held on every fold, clearly on four; on fold 3 it held but
# not clearly (kept teacher minus pseudo-label +0.015). Fold 3 has no seed-1 baselines: its seed-1
# supervised and mean-teacher models (session 35) are not on this machine, so they are retrained
# here (same command, data and seed) and the baselines are run on top of them.
#
# Readings, fixed in session 39 before any figure of these runs:
#  (f) reproduction: this run's supervised and kept mean-teacher test DSC on fold 3 at seed 1 are
#      reported beside session 35's (0.814 supervised, 0.889 kept teacher). If they differ, both are
#      reported, and the six-row comparison uses this run's models only (one training run per row).
#  (c) crossval_longer_baselines.sh's rule, for the six rows of fold 3 at seed 1.
#  (g) fold 3's ordering at two seeds: the seed-1 verdict of (c) is reported beside seed 2's
#      ("holds, not clearly"); no pooling across seeds.
# About 100-130 minutes on this AVX-512 host with both cores; resumes from checkpoints if rerun.
set -euo pipefail
cd "$(dirname "$0")/../../.."
L=docs/results/logs
bash $L/crossval_longer_seed.sh 3 1 > "$L/crossval_longer_fold3_seed1_s39.log" 2>&1
bash $L/crossval_longer_baselines.sh 3 1 > "$L/crossval_longer_baselines_fold3_seed1.log" 2>&1
echo "all done $(date -Is)"

#!/usr/bin/env bash
# The three baselines at the longer budget (session 36): pseudo-label, Π-model and temporal ensemble,
# 1200 iterations each on top of the 2400-iteration supervised model of crossval_longer_seed.sh K SEED
# (same output folder: the finished supervised model is reused, not retrained).
#
# Why: sessions 30-35 reran mean teacher at twice the supervised budget, but not the baselines, so
# at that budget only "mean teacher above fully supervised" was tested, not the rest of the paper's
# ordering (above the three baselines). This fills the six rows on the folds run at seed 1 this
# session (2 and 5, picked for the seed replication before any baseline figure).
#
# Reading, fixed in session 36 before any figure of these runs:
#  (c) on a fold, the paper's ordering holds at this budget if the kept mean-teacher role (the better
#      of teacher and student on validation) has a higher test DSC than each baseline and the
#      supervised row; "clearly" if the paired bootstrap 95 % range (per vein frame, misses scored 0)
#      of kept minus the best baseline lies above zero. Otherwise the best baseline is named.
# Report: PYTHONPATH=.:docs/results/logs python docs/results/logs/crossval_longer_baselines_report.py K SEED
set -euo pipefail
cd "$(dirname "$0")/../../.."
K=${1:?fold}
SEED=${2:?seed}
V=.venv/bin/venibot
echo "start $(date -Is) fold $K seed $SEED baselines"
md5sum data/sim_cv_s0.npz
test -f "runs/crossval_longer_seed$SEED/fold$K/results.json" || { echo "run crossval_longer_seed.sh $K $SEED first"; exit 2; }
/usr/bin/time -v $V crossval --data data/sim_cv_s0.npz --sup-budget 2400 --budget 1200 \
  --methods pseudo_label,pi_model,temporal_ensemble --folds "$K" --eval-every 400 \
  --out "runs/crossval_longer_seed$SEED" --seed "$SEED" --threads 2 --no-progress
echo "done $(date -Is) fold $K seed $SEED baselines"

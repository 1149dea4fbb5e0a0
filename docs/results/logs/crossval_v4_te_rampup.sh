#!/usr/bin/env bash
# The temporal-ensemble row of the fourth cross-validation run again, with Laine & Aila's
# ramp-up of the consistency weight (exp(-5(1-t/T)^2) over the first T = 150 of 600
# iterations), as crossval_v4_pi_rampup.sh did for the Π-model (session 11/13): same ramp
# length, fixed there before any ramped figure; same folds, supervised models (run 4's,
# copied), seed and settings otherwise. One thread per fold (session 14).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
FOLDS=${FOLDS:-1}
echo "start $(date -Is) folds $FOLDS"
for k in ${FOLDS//,/ }; do
  mkdir -p runs/crossval_v4_te_rampup/fold$k
  [ -d runs/crossval_v4_te_rampup/fold$k/supervised ] || cp -r runs/crossval_v4/fold$k/supervised runs/crossval_v4_te_rampup/fold$k/
done
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods temporal_ensemble --rampup-iters 150 \
  --folds "$FOLDS" --out runs/crossval_v4_te_rampup --threads 1 --no-progress
echo "done $(date -Is)"

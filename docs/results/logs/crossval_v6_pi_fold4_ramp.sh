#!/usr/bin/env bash
# Session 16, 17:12: change of plan for crossval_v6_pi_folds45.sh. Its Π-model steps ran at
# ~6 s on one thread with the two folds side by side (the supervised models took 40 min), so
# constant + ramp-up on both folds would have run past the session. Fold 5 was stopped at
# its 11th Π-model iteration (its fresh supervised model is kept, runs/, not used); fold 4's
# constant-λ2 run goes on, and its ramp-up runs here beside it, from the same supervised
# model (copied), so fold 4 is a paired comparison like folds 1-3.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods pi_model --rampup-iters 150 \
  --folds 4 --out runs/crossval_v6_pi_ramp --threads 1 --no-progress
echo "done $(date -Is)"

#!/usr/bin/env bash
# Session 16, 17:58: fold 5 of the Π-model ramp-up after all, once fold 4 had finished and the
# cores were free: constant λ2 and the ramp-up (T = 150) side by side, one thread each, from
# the fresh supervised model crossval_v6_pi_folds45.sh trained (copied to the ramp folder).
# The constant run stopped at 17:12 (iteration 11, no checkpoint yet) was removed and restarted.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods pi_model \
  --folds 5 --out runs/crossval_v6_pi_const --threads 1 --no-progress > docs/results/logs/crossval_v6_pi_fold5_const.log 2>&1 &
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods pi_model --rampup-iters 150 \
  --folds 5 --out runs/crossval_v6_pi_ramp --threads 1 --no-progress > docs/results/logs/crossval_v6_pi_fold5_ramp.log 2>&1 &
wait
echo "done $(date -Is)"

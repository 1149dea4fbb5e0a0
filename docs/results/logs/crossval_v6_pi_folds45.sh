#!/usr/bin/env bash
# Session 16 (2026-12-17): the Π-model's consistency ramp-up on folds 4 and 5, which
# crossval_v4_pi_rampup.sh measured on folds 1-3 only. Run 4's supervised models (a chain
# resumed from run 3) are not in this checkout (runs/ is not in git), so each fold trains a
# fresh supervised model here (1200 iterations, the CLI's own schedule) and runs the Π-model
# twice from it, 600 iterations each: the paper's constant λ2 and the ramp-up with T = 150
# (the length fixed in session 11). Both rows share the start, so they compare with each
# other; against run 4's rows they differ by the supervised start. One thread per fold,
# folds 4 and 5 side by side. Stopped at 17:12 for fold 5 and replaced for fold 4's ramp-up by
# crossval_v6_pi_fold4_ramp.sh (too slow to finish here; see there).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
[ -f data/sim_cv_s0.npz ] || $V dataset simulate --out data/sim_cv_s0.npz --volunteers 40 --frames 30 --labeled 10 --seed 0 --no-progress
md5sum data/sim_cv_s0.npz
echo "start $(date -Is)"
fold() {
  local k=$1 c=runs/crossval_v6_pi_const r=runs/crossval_v6_pi_ramp
  $V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods pi_model \
    --folds $k --out $c --threads 1 --no-progress
  mkdir -p $r/fold$k
  [ -d $r/fold$k/supervised ] || cp -r $c/fold$k/supervised $r/fold$k/
  $V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods pi_model --rampup-iters 150 \
    --folds $k --out $r --threads 1 --no-progress
  echo "fold $k done $(date -Is)"
}
fold 4 > docs/results/logs/crossval_v6_pi_fold4.log 2>&1 &
fold 5 > docs/results/logs/crossval_v6_pi_fold5.log 2>&1 &
wait
echo "done $(date -Is)"

#!/usr/bin/env bash
# The temporal-ensemble row of the fourth cross-validation run again, with the ramp-up of
# crossval_v4_pi_rampup.sh (T = 150 of 600 iterations, fixed there before any ramped figure;
# run 4's supervised models copied, its settings otherwise). One thread per fold (session 14:
# FOLDS=1,3, then FOLDS=2,4,5).
METHOD=temporal_ensemble OUT=runs/crossval_v4_te_rampup exec bash "$(dirname "$0")/crossval_v4_pi_rampup.sh"

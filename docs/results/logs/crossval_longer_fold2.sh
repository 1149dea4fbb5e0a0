#!/usr/bin/env bash
# Session 30: is the 1200-iteration cross-validation an artefact of its budget? One fold trained
# longer: fully supervised 2400 iterations (2x run 5's; BCE -> focal at 1200, as the trainer does at
# half the budget), then mean teacher 1200 iterations (run 5's) from that supervised model.
# (First written as 4800 / 2400; stopped after 175 supervised iterations, before any validation
# figure, when the step time here, ~1 s supervised, showed it would outlast the session.)
# Validation every 400 iterations gives the curves (CSV logs under the run folder).
#
# Fold chosen before any figure: fold 2, the fold with the weakest supervised row in run 5 (0.586)
# and the one where the unlabeled term's sign flipped between 600 and 1200 iterations (ablation):
# the fold where more supervised iterations have the most room to close mean teacher's lead.
# Same data (data/sim_cv_s0.npz, seed 0 simulator set), same seed (0) and settings as run 5.
#
# Reading, fixed before any figure: mean teacher's lead survives the longer budget on this fold
# if the better mean-teacher row's test DSC exceeds the 2400-iteration supervised row's with the
# paired bootstrap 95 % range (over test vein frames, misses scored 0) above zero. Either way the
# result is recorded beside run 5's fold-2 row (supervised 0.586, student 0.747, teacher 0.806).
set -euo pipefail
cd "$(dirname "$0")/../../.."
V=.venv/bin/venibot
echo "start $(date -Is)"
if [ ! -f data/sim_cv_s0.npz ]; then
  $V dataset simulate --out data/sim_cv_s0.npz --volunteers 40 --frames 30 --labeled 10 --seed 0
fi
md5sum data/sim_cv_s0.npz
/usr/bin/time -v $V crossval --data data/sim_cv_s0.npz --sup-budget 2400 --budget 1200 \
  --methods mean_teacher --folds 2 --eval-every 400 --out runs/crossval_longer --threads 2 --no-progress
echo "done $(date -Is)"

#!/usr/bin/env bash
# The Π-model row of the fourth cross-validation run again, with Laine & Aila's ramp-up of
# the consistency weight (exp(-5(1-t/T)^2) over the first T = 150 of 600 iterations, a
# quarter of the budget as their 80 of 300 epochs), which the paper's total loss leaves out
# and run 4 (like run 3) ran without. Same folds, the same supervised models (run 4's,
# copied: the trainer finds them finished), seed and settings otherwise. Ramp length fixed
# here before any ramped figure was seen. One thread, beside run 4 on two.
# METHOD/OUT run another row the same way (crossval_v4_te_rampup.sh: the temporal ensemble).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
FOLDS=${FOLDS:-1}  # fold 1 ran 19:59-20:18 (session 11); folds 2 and 3 in session 13 (FOLDS=2, FOLDS=3 side by side)
METHOD=${METHOD:-pi_model}
OUT=${OUT:-runs/crossval_v4_pi_rampup}
echo "start $(date -Is) folds $FOLDS"
for k in ${FOLDS//,/ }; do
  mkdir -p $OUT/fold$k
  [ -d $OUT/fold$k/supervised ] || cp -r runs/crossval_v4/fold$k/supervised $OUT/fold$k/
done
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --methods $METHOD --rampup-iters 150 \
  --folds "$FOLDS" --out $OUT --threads 1 --no-progress
echo "done $(date -Is)"

#!/usr/bin/env bash
# Fourth cross-validation run: a larger budget than the third (600 supervised + 200 per
# semi-supervised method). The third run's supervised checkpoints (iteration 600: BCE until
# 300, focal loss after) are continued to 1200 focal-loss iterations in all (the trainer
# resumes them: same settings, only the budget grows); every semi-supervised method then
# starts afresh from the new supervised model and runs 600 iterations. Same data, seed and
# configuration as the third run otherwise. Two threads (beside it only the one-fold Π-model
# ramp-up probe, 19:59-20:18, crossval_v4_pi_rampup.sh, on one thread).
# Started 19:42 with --budget 300 and restarted at 19:48 with 600 (fold 1's mean teacher
# resumed from its iteration-200 checkpoint; the budget may grow on resume, the lr is constant).
# At 19:54 restarted on one thread (resuming) to free a core for a training run, and 30 s later
# back on two (resuming) when that run was dropped. At 20:38 split into two one-thread
# processes (folds 2,4 and 3,5) and at 20:40 back to this one two-thread process: training
# steps ran 1.9-2.1x slower on one thread, so the split gained nothing and would have
# finished fewer whole folds. Each restart resumes from the checkpoints (every 50 iterations).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
for k in 1 2 3 4 5; do
  mkdir -p runs/crossval_v4/fold$k
  [ -d runs/crossval_v4/fold$k/supervised ] || cp -r runs/crossval_v3/fold$k/supervised runs/crossval_v4/fold$k/
done
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 600 --out runs/crossval_v4 --report docs/results/crossval_v4/crossval.md --threads 2 --no-progress
echo "done $(date -Is)"

#!/usr/bin/env bash
# Session 15 (2026-12-17): data/ is not in git, and a new checkout starts without it. This
# rebuilds every simulated set the shipped-weights rounds 12-16 train, validate and test on,
# with the commands and seeds their scripts name (two jobs at a time on the two cores).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
mkdir -p data
echo "start $(date -Is)"
(
  $V dataset simulate --out data/sim_train_s20.npz --volunteers 320 --frames 30 --labeled 200 --seed 20 --no-progress
  $V dataset simulate --out data/sim_val2_s23.npz --volunteers 40 --frames 30 --labeled 40 --seed 23 --no-progress
  for s in 22 24 25 26 27 28; do
    $V dataset simulate --out data/sim_test_s$s.npz --volunteers 20 --frames 30 --labeled 20 --seed $s --no-progress
  done
  echo "simulator sets done $(date -Is)"
) &
(
  $V dataset phantom --out data/phantom_train_s30.npz --frames 3000 --seed 30 --no-progress
  $V dataset phantom --out data/phantom_train_s31_fill.npz --frames 3000 --seed 31 --lumen-fill 0.6 --no-progress
  $V dataset phantom --out data/phantom_train_s32_fill.npz --frames 3000 --seed 32 --lumen-fill 0.6 --no-progress
  $P docs/results/logs/multigrid_dataset.py data/multigrid_train_s40_v2.npz 40 150
  echo "phantom and multigrid sets done $(date -Is)"
) &
wait
md5sum data/*.npz
echo "done $(date -Is)"

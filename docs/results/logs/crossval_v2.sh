#!/usr/bin/env bash
# Second cross-validation run: relabeled simulator (lumen labeled where the coupling >= 0.2),
# budget 600 supervised + 120 per semi-supervised method, one thread (the shipped model's
# training ran on the other core at the same time).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V dataset simulate --out data/sim_cv_s0.npz --volunteers 40 --frames 30 --labeled 10 --seed 0 --no-progress
$V crossval --data data/sim_cv_s0.npz --sup-budget 600 --budget 120 --out runs/crossval_v2 --report docs/results/crossval.md --threads 1 --no-progress
echo "done $(date -Is)"

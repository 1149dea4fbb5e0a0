#!/usr/bin/env bash
# Third cross-validation run: the simulator's current labels (only lumens the probe resolves,
# full height >= 0.54 mm, since 2026-12-13 13:25), budget 600 supervised + 200 per
# semi-supervised method (second run: 120), one thread (a shipped-model round trained on the
# other core at the same time).
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
$V dataset simulate --out data/sim_cv_s0.npz --volunteers 40 --frames 30 --labeled 10 --seed 0 --no-progress
$V crossval --data data/sim_cv_s0.npz --sup-budget 600 --budget 200 --out runs/crossval_v3 --report docs/results/crossval_v3/crossval.md --threads 1 --no-progress
echo "done $(date -Is)"

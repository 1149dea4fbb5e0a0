#!/usr/bin/env bash
# Round-10 test figures, read after the choice (round10_eval.sh kept round 9): rounds 10 and
# 10b on the six test populations, as round 9 and round 4 were (multi_seed_test_round9_round4.json).
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
echo "start $(date -Is)"
$P $L/multi_seed_test.py $L/multi_seed_test_round10.json \
  round10=runs/shipped_v10/venibot_semi_resnext_unet.safetensors round10b=runs/shipped_v10b/venibot_semi_resnext_unet.safetensors \
  -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
echo "done $(date -Is)"

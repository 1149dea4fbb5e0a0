#!/usr/bin/env bash
# Round-9 test figures, read after the choice (round9_eval.sh): the relabeled test set through
# the engine with a breakdown, and the robustness probe (primary role).
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R9=runs/shipped_v9/venibot_semi_resnext_unet.safetensors
echo "start $(date -Is)"
$P $L/shipped_eval_v4.py $R9 data/sim_test_s22.npz $L/shipped_test_engine_v9.json
$P $L/robustness_probe.py $R9 data/sim_test_s22.npz $L/robustness_v9.json openvino-int8 primary
$P $L/errors_by_lumen_height.py $R9 data/sim_test_s22.npz 22 $L/errors_by_height_round9_test.json
echo "done $(date -Is)"

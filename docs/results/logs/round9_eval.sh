#!/usr/bin/env bash
# Round-9 evaluation, in the order of the choice rule: validation and the external probe
# first (the choice), the test set only after it.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R4=resources/models/venibot_semi_resnext_unet.safetensors
R6=resources/models/venibot_semi_resnext_unet_robust.safetensors
R9=runs/shipped_v9/venibot_semi_resnext_unet.safetensors
echo "start $(date -Is)"
$P $L/val2_choice.py $L/val2_choice_round9.json round4=$R4 round6=$R6 round9=$R9
$P $L/external_phantom_probe.py $L/external_phantom_round9.json round4=$R4 round6=$R6 round9=$R9
$P $L/errors_by_lumen_height.py $R9 data/sim_val2_s23.npz 23 $L/errors_by_height_round9_val2.json
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round9.json round4=$R4 round6=$R6 round9=$R9
echo "choice made $(date -Is)"

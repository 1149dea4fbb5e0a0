#!/usr/bin/env bash
# Round-10 evaluation, in the order of the choice rule (shipped_train_v10.sh / v10b.sh):
# validation, the external probe and pymust first (the choice), the test sets only after it
# (round10_test.sh).
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R9=resources/models/venibot_semi_resnext_unet.safetensors
R10=runs/shipped_v10/venibot_semi_resnext_unet.safetensors
R10B=runs/shipped_v10b/venibot_semi_resnext_unet.safetensors
C="round9=$R9 round10=$R10 round10b=$R10B"
echo "start $(date -Is)"
$P $L/val2_choice.py $L/val2_choice_round10.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round10.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round10.json $C
$P $L/round10_choice.py $L/val2_choice_round10.json $L/external_phantom_round10.json $L/pymust_round10.json $L/round10_choice.json
echo "choice made $(date -Is)"

#!/usr/bin/env bash
# Round-12 evaluation in the order of its choice rule (shipped_train_v12.sh): both files on the
# multi-grid validation population (seed 41), val2, the external phantoms and pymust (the
# choice); then the test figures of round 12 alone (round 11's, same code, are on file:
# multi_seed_test_round11.json, multigrid_test_s93_round11.json).
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R11=runs/shipped_v11/venibot_semi_resnext_unet.safetensors
R12=runs/shipped_v12/venibot_semi_resnext_unet.safetensors
C="round11=$R11 round12=$R12"
echo "start $(date -Is)"
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round12.json $C
$P $L/val2_choice.py $L/val2_choice_round12.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round12.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round12.json $C
$P $L/round12_choice.py $L/multigrid_val_s41_round12.json $L/val2_choice_round12.json \
  $L/external_phantom_round12.json $L/pymust_round12.json $L/round12_choice.json
echo "choice made $(date -Is)"
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round12.json round12=$R12
$P $L/multi_seed_test.py $L/multi_seed_test_round12.json round12=$R12 -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
echo "done $(date -Is)"

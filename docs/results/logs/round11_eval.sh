#!/usr/bin/env bash
# Round-11 evaluation in the order of its choice rule (shipped_train_v11.sh): the multi-grid
# validation population (seed 41), val2, the external phantoms and pymust first (the choice),
# the test figures only after it (six test sets, the seed-93 grids).
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R9=resources/models/venibot_semi_resnext_unet.safetensors
R11=runs/shipped_v11/venibot_semi_resnext_unet.safetensors
C="round9=$R9 round11=$R11"
echo "start $(date -Is)"
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round11.json $C
$P $L/val2_choice.py $L/val2_choice_round11.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round11.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round11.json $C
$P $L/round11_choice.py $L/multigrid_val_s41_round11.json $L/val2_choice_round11.json \
  $L/external_phantom_round11.json $L/pymust_round11.json $L/round11_choice.json
echo "choice made $(date -Is)"
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round11.json $C
$P $L/multi_seed_test.py $L/multi_seed_test_round11.json $C -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
echo "done $(date -Is)"

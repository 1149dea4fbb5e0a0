#!/usr/bin/env bash
# Round-13 evaluation in the order of its choice rule (shipped_train_v13.sh): both files on the
# choice checks first, then the test figures (the 40 pymust frames of seed 12 for both; the
# six test sets and the seed-93 grids for round 13, round 12's are on file).
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R12=runs/shipped_v12/venibot_semi_resnext_unet.safetensors
R13=runs/shipped_v13/venibot_semi_resnext_unet.safetensors
C="round12=$R12 round13=$R13"
echo "start $(date -Is)"
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round13.json $C
$P $L/val2_choice.py $L/val2_choice_round13.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round13.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round13.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_s13_val.npz $L/pymust_s13_val_round13.json $C
$P $L/round13_choice.py $L/multigrid_val_s41_round13.json $L/val2_choice_round13.json \
  $L/external_phantom_round13.json $L/pymust_round13.json $L/pymust_s13_val_round13.json $L/round13_choice.json
echo "choice made $(date -Is)"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round13.json $C
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round13.json round13=$R13
$P $L/multi_seed_test.py $L/multi_seed_test_round13.json round13=$R13 -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
echo "done $(date -Is)"

#!/usr/bin/env bash
# Round-16 evaluation in the order of its choice rule (shipped_train_v16.sh): round 12 and the
# five candidates on the multi-grid validation population (seed 41), val2, the 56 pymust
# validation frames, pymust (six frames), the external phantoms; the choice; then the test
# figures of round 12 and the chosen file.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v16
R12=runs/shipped_v12/venibot_semi_resnext_unet.safetensors
NAMES="round16 end wise25 wise50 wise75"
C="round12=$R12"
for n in $NAMES; do C="$C $n=$R/$n.safetensors"; done
echo "start $(date -Is)"
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round16.json $C
$P $L/val2_choice.py $L/val2_choice_round16.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_round16.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round16.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round16.json $C
$P $L/round16_choice.py $L/multigrid_val_s41_round16.json $L/val2_choice_round16.json \
  $L/external_phantom_round16.json $L/pymust_round16.json $L/pymust_val_s13_s14_round16.json $L/round16_choice.json $NAMES
echo "choice made $(date -Is)"
CHOSEN=$($P -c "import json; print(json.load(open('$L/round16_choice.json'))['choice'])")
T="round12=$R12"
[ "$CHOSEN" != round12 ] && T="$T $CHOSEN=$R/$CHOSEN.safetensors"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round16.json $T
$P $L/multi_seed_test.py $L/multi_seed_test_round16.json $T -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round16.json $T
echo "done $(date -Is)"

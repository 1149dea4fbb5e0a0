#!/usr/bin/env bash
# Round-19 evaluation in the order of its choice rule (shipped_train_v19.sh): round 18 and the
# five candidates on the validation sets; the choice (round19_choice.py); then the test figures
# and the faint-lumen probe of round 18, the chosen file and `end`.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v19
NAMES="round19 end wise25 wise50 wise75"
C="round18=$R/round18.safetensors"
for n in $NAMES; do C="$C $n=$R/$n.safetensors"; done
echo "start $(date -Is)"
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round19.json $C
$P $L/val2_choice.py $L/val2_choice_round19.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_round19.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round19.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round19.json $C
$P $L/round19_choice.py $L/multigrid_val_s41_round19.json $L/val2_choice_round19.json \
  $L/external_phantom_round19.json $L/pymust_round19.json $L/pymust_val_s13_s14_round19.json $L/round19_choice.json $NAMES
echo "choice made $(date -Is)"
CHOSEN=$($P -c "import json; print(json.load(open('$L/round19_choice.json'))['choice'])")
T="round18=$R/round18.safetensors"
[ "$CHOSEN" != round18 ] && [ "$CHOSEN" != end ] && T="$T $CHOSEN=$R/$CHOSEN.safetensors"
T="$T end=$R/end.safetensors"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round19.json $T
$P $L/multi_seed_test.py $L/multi_seed_test_round19.json $T -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round19.json $T
$P $L/contrast_size_sweep.py $L/contrast_size_sweep_round19.json $T
echo "done $(date -Is)"

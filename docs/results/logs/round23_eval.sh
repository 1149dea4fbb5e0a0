#!/usr/bin/env bash
# Round-23 evaluation (session 25), written before any figure of round 23's files.
# Candidates, fixed now, all field of view "centre" (mark_view.py):
#   round23  the fine-tune's export (shipped_train_v23.sh: best val2 frame DSC of 250 ... 2000);
#   mid1000, mid1500  its models at iterations 1000 and 1500;  end23  at iteration 2000.
# Choice rule, fixed now: round23_choice.py (round 22's conditions against round 18, plus the
# CI's tests of the default file passing with the candidate in its place).
# Read after the choice whatever it is: the six test sets and pymust test (seed 12) for all,
# the seed-93 grids and contrast_size_sweep.py for round 18 and the chosen file.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v23
echo "start $(date -Is)"
$P $L/mark_view.py $R/round23_raw.safetensors $R/round23.safetensors centre
$P $L/mark_view.py $R/mid1000_raw.safetensors $R/mid1000.safetensors centre
$P $L/mark_view.py $R/mid1500_raw.safetensors $R/mid1500.safetensors centre
$P $L/mark_view.py $R/end_raw.safetensors $R/end23.safetensors centre
NAMES="round23 mid1000 mid1500 end23"
C="round18=$R/round18.safetensors"
for n in $NAMES; do C="$C $n=$R/$n.safetensors"; done
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round23.json $C
$P $L/val2_choice.py $L/val2_choice_round23.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_round23.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round23.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round23.json $C
bash $L/ci_tests_as_default.sh $L/ci_tests_round23.json $C
$P $L/round23_choice.py $L/multigrid_val_s41_round23.json $L/val2_choice_round23.json \
  $L/external_phantom_round23.json $L/pymust_round23.json $L/pymust_val_s13_s14_round23.json \
  $L/ci_tests_round23.json $L/round23_choice.json $NAMES
echo "choice made $(date -Is)"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round23.json $C
$P $L/multi_seed_test.py $L/multi_seed_test_round23.json $C -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
CHOICE=$($P -c "import json; print(json.load(open('$L/round23_choice.json'))['choice'])")
T="round18=$R/round18.safetensors"
[ "$CHOICE" != round18 ] && T="$T $CHOICE=$R/$CHOICE.safetensors"
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round23.json $T
$P $L/contrast_size_sweep.py $L/contrast_size_sweep_round23.json $T
$P $L/ci_guards_round22.py $L/ci_guards_round23.json $T
echo "done $(date -Is)"

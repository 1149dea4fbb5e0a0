#!/usr/bin/env bash
# Round-23 evaluation (session 25), written before any figure of round 23's files.
# Candidates, fixed now, all field of view "centre" (mark_view.py):
#   round23  the fine-tune's export (shipped_train_v23.sh: best val2 frame DSC of 250 ... 2000);
#   mid1000, mid1500  its models at iterations 1000 and 1500;  end23  at iteration 2000.
# Choice rule, fixed now: round23_choice.py (round 22's conditions against round 18, plus the
# CI's tests of the default file passing with the candidate in its place).
# Read after the choice whatever it is: the six test sets and pymust test (seed 12) for all,
# the seed-93 grids and contrast_size_sweep.py for round 18 and the chosen file.
# The shared part (marking, scoring, the choice, the six test sets) is centre_view_eval.sh,
# folded out of this script and round24_eval.sh after both had run.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v23
echo "start $(date -Is)"
bash $L/centre_view_eval.sh $R round23 round23 mid1000 mid1500 end23
CHOICE=$($P -c "import json; print(json.load(open('$L/round23_choice.json'))['choice'])")
T="round18=$R/round18.safetensors"
[ "$CHOICE" != round18 ] && T="$T $CHOICE=$R/$CHOICE.safetensors"
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round23.json $T
$P $L/contrast_size_sweep.py $L/contrast_size_sweep_round23.json $T
$P $L/ci_guards_round22.py $L/ci_guards_round23.json $T
echo "done $(date -Is)"

#!/usr/bin/env bash
# Round-24 evaluation (session 25), written before any figure of round 24's files.
# Candidates, fixed now, all field of view "centre": round24 (the export of shipped_train_v24.sh),
# mid500 and mid1000 (iterations 500 and 1000), end24 (iteration 1500).
# Choice rule, fixed now: round 23's (round23_choice.py), with condition (6)'s tests as fixed
# after round 23 (the simulator file's test names SIMULATOR_WEIGHTS).
# Read after the choice whatever it is: the six test sets, pymust test (seed 12) and the CI
# guards' counts for all.
# The shared part (marking, scoring, the choice, the six test sets) is centre_view_eval.sh,
# folded out of this script and round23_eval.sh after both had run.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v24
echo "start $(date -Is)"
bash $L/centre_view_eval.sh $R round24 round24 mid500 mid1000 end24
$P $L/ci_guards_round22.py $L/ci_guards_round24.json round24=$R/round24.safetensors mid500=$R/mid500.safetensors mid1000=$R/mid1000.safetensors end24=$R/end24.safetensors
echo "done $(date -Is)"

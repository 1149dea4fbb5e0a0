#!/usr/bin/env bash
# Round-24 evaluation (session 25), written before any figure of round 24's files.
# Candidates, fixed now, all field of view "centre": round24 (the export of shipped_train_v24.sh),
# mid500 and mid1000 (iterations 500 and 1000), end24 (iteration 1500).
# Choice rule, fixed now: round 23's (round23_choice.py), with condition (6)'s tests as fixed
# after round 23 (the simulator file's test names SIMULATOR_WEIGHTS).
# Read after the choice whatever it is: the six test sets, pymust test (seed 12) and the CI
# guards' counts for all.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v24
echo "start $(date -Is)"
NAMES="round24 mid500 mid1000 end24"
$P $L/mark_view.py $R/round24_raw.safetensors $R/round24.safetensors centre
$P $L/mark_view.py $R/mid500_raw.safetensors $R/mid500.safetensors centre
$P $L/mark_view.py $R/mid1000_raw.safetensors $R/mid1000.safetensors centre
$P $L/mark_view.py $R/end_raw.safetensors $R/end24.safetensors centre
C="round18=$R/round18.safetensors"
for n in $NAMES; do C="$C $n=$R/$n.safetensors"; done
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round24.json $C
$P $L/val2_choice.py $L/val2_choice_round24.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_round24.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round24.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round24.json $C
bash $L/ci_tests_as_default.sh $L/ci_tests_round24.json $C
$P $L/round23_choice.py $L/multigrid_val_s41_round24.json $L/val2_choice_round24.json \
  $L/external_phantom_round24.json $L/pymust_round24.json $L/pymust_val_s13_s14_round24.json \
  $L/ci_tests_round24.json $L/round24_choice.json $NAMES
echo "choice made $(date -Is)"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round24.json $C
$P $L/multi_seed_test.py $L/multi_seed_test_round24.json $C -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
$P $L/ci_guards_round22.py $L/ci_guards_round24.json ${C#round18=$R/round18.safetensors }
echo "done $(date -Is)"

#!/usr/bin/env bash
# Round-20 evaluation in the order of its choice rule (shipped_train_v20.sh): round 18 and the
# three candidates on the validation sets; the choice (round19_choice.py); then the replication:
# the test figures and the faint-lumen probe of round 18, round20 and end.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v20
NAMES="round20 end wise25"
C="round18=$R/round18.safetensors"
for n in $NAMES; do C="$C $n=$R/$n.safetensors"; done
echo "start $(date -Is)"
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round20.json $C
$P $L/val2_choice.py $L/val2_choice_round20.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_round20.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round20.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round20.json $C
$P $L/round19_choice.py $L/multigrid_val_s41_round20.json $L/val2_choice_round20.json \
  $L/external_phantom_round20.json $L/pymust_round20.json $L/pymust_val_s13_s14_round20.json $L/round20_choice.json $NAMES
echo "choice made $(date -Is)"
T="round18=$R/round18.safetensors round20=$R/round20.safetensors end=$R/end.safetensors"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round20.json $T
$P $L/multi_seed_test.py $L/multi_seed_test_round20.json $T -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round20.json $T
$P $L/contrast_size_sweep.py $L/contrast_size_sweep_round20.json $T
echo "done $(date -Is)"

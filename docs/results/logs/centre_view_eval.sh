#!/usr/bin/env bash
# The evaluation and choice that round23_eval.sh and round24_eval.sh share (session 25; folded
# together after both had run).
#   bash docs/results/logs/centre_view_eval.sh RUN_DIR TAG CANDIDATE...
# Each CANDIDATE is marked field of view $VIEW (default "centre"; session 27: VIEW=full) from RUN_DIR/<CANDIDATE>_raw.safetensors
# (end*: RUN_DIR/end_raw.safetensors), scored beside round 18 on the validation sets, the
# external phantoms and condition (6)'s CI tests, and chosen by round23_choice.py into
# TAG_choice.json; then, whatever the choice, pymust test (seed 12) and the six test sets.
# Every JSON is docs/results/logs/<what>_TAG.json.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=$1 TAG=$2; shift 2
NAMES="$*"
C="round18=$R/round18.safetensors"
for n in $NAMES; do
  raw=$R/${n}_raw.safetensors
  [[ $n == end* ]] && raw=$R/end_raw.safetensors
  $P $L/mark_view.py "$raw" "$R/$n.safetensors" "${VIEW:-centre}"
  C="$C $n=$R/$n.safetensors"
done
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_$TAG.json $C
$P $L/val2_choice.py $L/val2_choice_$TAG.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_$TAG.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_$TAG.json $C
$P $L/external_phantom_probe.py $L/external_phantom_$TAG.json $C
bash $L/ci_tests_as_default.sh $L/ci_tests_$TAG.json $C
$P $L/round23_choice.py $L/multigrid_val_s41_$TAG.json $L/val2_choice_$TAG.json \
  $L/external_phantom_$TAG.json $L/pymust_$TAG.json $L/pymust_val_s13_s14_$TAG.json \
  $L/ci_tests_$TAG.json $L/${TAG}_choice.json $NAMES
echo "choice made $(date -Is)"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_$TAG.json $C
$P $L/multi_seed_test.py $L/multi_seed_test_$TAG.json $C -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz

#!/usr/bin/env bash
# Round-22 evaluation (session 24), written before any figure of round 22's files.
# Candidates, fixed now. Field of view "centre" (the frame's centre 64 x 64 at its own scale):
#   r18centre  round 18's weights unchanged, fed the centre view;
#   round22    the centre-view fine-tune's export (shipped_train_v22.sh);
#   end22      its iteration-1500 models.
# and each of those and round 18 itself (full view) with a presence threshold picked on val2
# by presence_sweep.py (the smallest of 0.55 ... 0.9 at which val2 false positives are <= 2 %):
#   r18centre_p, round22_p, end22_p, round18p.
# Choice rule, fixed now: round22_choice.py (round 19's robustness conditions against round 18;
# on val2 more of the four targets met than round 18, ties to frame DSC).
# Read after the choice whatever it is: the six test sets and pymust test (seed 12) for all,
# the seed-93 grids and contrast_size_sweep.py for round 18 and the chosen file.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v22
echo "start $(date -Is)"
$P $L/mark_view.py $R/round18.safetensors $R/r18centre.safetensors centre
$P $L/mark_view.py $R/round22_raw.safetensors $R/round22.safetensors centre
$P $L/mark_view.py $R/end_raw.safetensors $R/end22.safetensors centre
$P $L/presence_sweep.py data/sim_val2_s23.npz $L/presence_sweep_val2_round22.json \
  round18=$R/round18.safetensors r18centre=$R/r18centre.safetensors round22=$R/round22.safetensors end22=$R/end22.safetensors
pick() { $P -c "import json,sys; print(json.load(open('$L/presence_sweep_val2_round22.json'))['files'][sys.argv[1]]['pick'])" "$1"; }
$P $L/mark_view.py $R/round18.safetensors $R/round18p.safetensors full "$(pick round18)"
$P $L/mark_view.py $R/round18.safetensors $R/r18centre_p.safetensors centre "$(pick r18centre)"
$P $L/mark_view.py $R/round22_raw.safetensors $R/round22_p.safetensors centre "$(pick round22)"
$P $L/mark_view.py $R/end_raw.safetensors $R/end22_p.safetensors centre "$(pick end22)"
echo "candidates written $(date -Is)"
NAMES="r18centre round22 end22 round18p r18centre_p round22_p end22_p"
C="round18=$R/round18.safetensors"
for n in $NAMES; do C="$C $n=$R/$n.safetensors"; done
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round22.json $C
$P $L/val2_choice.py $L/val2_choice_round22.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_round22.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round22.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round22.json $C
$P $L/round22_choice.py $L/multigrid_val_s41_round22.json $L/val2_choice_round22.json \
  $L/external_phantom_round22.json $L/pymust_round22.json $L/pymust_val_s13_s14_round22.json $L/round22_choice.json $NAMES
echo "choice made $(date -Is)"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round22.json $C
$P $L/multi_seed_test.py $L/multi_seed_test_round22.json $C -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
CHOICE=$($P -c "import json; print(json.load(open('$L/round22_choice.json'))['choice'])")
T="round18=$R/round18.safetensors"
[ "$CHOICE" != round18 ] && T="$T $CHOICE=$R/$CHOICE.safetensors"
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round22.json $T
$P $L/contrast_size_sweep.py $L/contrast_size_sweep_round22.json $T
echo "done $(date -Is)"

#!/usr/bin/env bash
# Round-15 evaluation in the order of its choice rule (shipped_train_v15.sh): both files on the
# multi-grid validation population (seed 41), val2, the 56 pymust validation frames (seeds 13
# and 14, joined into pymust_frames_val_s13_s14.npz), pymust (six frames), the external
# phantoms; then the test figures.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R12=runs/shipped_v12/venibot_semi_resnext_unet.safetensors
R15=runs/shipped_v15/venibot_semi_resnext_unet.safetensors
C="round12=$R12 round15=$R15"
echo "start $(date -Is)"
$P - <<'PY'
import numpy as np
a, b = (np.load(f"docs/results/logs/pymust_frames_s1{s}_val.npz") for s in (3, 4))
np.savez_compressed("docs/results/logs/pymust_frames_val_s13_s14.npz",
                    frames=np.concatenate([a["frames"], b["frames"]]), masks=np.concatenate([a["masks"], b["masks"]]))
PY
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round15.json $C
$P $L/val2_choice.py $L/val2_choice_round15.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_round15.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round15.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round15.json $C
$P $L/round15_choice.py $L/multigrid_val_s41_round15.json $L/val2_choice_round15.json \
  $L/external_phantom_round15.json $L/pymust_round15.json $L/pymust_val_s13_s14_round15.json $L/round15_choice.json
echo "choice made $(date -Is)"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round15.json round15=$R15
$P $L/multi_seed_test.py $L/multi_seed_test_round15.json round15=$R15 -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round15.json round15=$R15
echo "done $(date -Is)"

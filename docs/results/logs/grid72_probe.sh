#!/usr/bin/env bash
# The network fed 72 x 72 frames, fine-tuned there (session 24, 2026-12-20; a probe, not a candidate).
# Written at 02:37, after round 21's choice (round 18 stayed) and before any figure of this probe.
# Why: every round and soup so far slides along one trade between missed thin veins and false
# positives. The one lever that moved it untrained was the frame's own grid (native_grid_probe.py:
# val2 failures 0.98 % against 1.52 %, false positives 8.9 % against 3.2 %), with a network
# trained at 64 x 64 and so misjudging the scale. Here round 18's student is fine-tuned with
# frames and targets resized to 72 x 72 (grid72_train.py; round 18's data, augmentation, loss
# and selection; lr 1e-4 annealed over 1500 iterations, seed 0), and the export is compared
# with round 18 at 64 x 64 along the presence-threshold trade (grid72_eval.py, eager fp32).
# Read, fixed now: val2, then the six test sets pooled. The probe extends the frontier if one
# of grid72's points has fewer failures and no more false positives than one of round 18's;
# it meets the targets if one point has DSC >= 0.90, failures <= 1 % and FP <= 2 %.
# Not shippable whatever it shows: the issue fixes the network input at 64 x 64, and the
# engine and its speed target are built for it; it is evidence for that product decision.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/grid72_v1
echo "start $(date -Is)"
mkdir -p $R && cp -n runs/shipped_v18/round18.safetensors $R/round18.safetensors
$P $L/grid72_train.py --data data/sim_train_s20.npz data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress --seed 0 \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init $R/round18.safetensors --init-role student \
  --lr-focal 1e-4 --budget 1500 --anneal-iters 1500 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/grid72.safetensors --fp16
echo "trained $(date -Is)"
cp $R/mean_teacher/eval_log.csv $L/grid72_probe_eval_log.csv
F="round18=$R/round18.safetensors@64 round18_at72=$R/round18.safetensors@72 grid72=$R/grid72.safetensors@72"
$P $L/grid72_eval.py $L/grid72_probe_val2.json $F -- data/sim_val2_s23.npz
$P $L/grid72_eval.py $L/grid72_probe_test.json $F -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
echo "done $(date -Is)"

#!/usr/bin/env bash
# Round-14 evaluation (shipped_train_v14.sh), everything under the 0.8 mm label rule:
# STAGE=r12 scores round 12 on the choice sets while round 14 trains (one thread beside it);
# STAGE=r14 scores round 14 on them, applies the rule, then reads the test figures of both.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R12=runs/shipped_v12/venibot_semi_resnext_unet.safetensors
R14=runs/shipped_v14/venibot_semi_resnext_unet.safetensors
export VAL2_DATA=data/sim_val2_s23_l08.npz MIN_LUMEN_MM=0.8  # the 0.8 mm labels (the default during the run)
echo "start ${STAGE} $(date -Is)"
if [ "$STAGE" = r12 ]; then N=round12; W=$R12; else N=round14; W=$R14; fi
$P $L/multigrid_eval.py 41 20 $L/l08_multigrid_val_s41_$N.json $N=$W
$P $L/val2_choice.py $L/l08_val2_choice_$N.json $N=$W
if [ "$STAGE" = r14 ]; then
  # Round 12's figures on these label-free sets are on file from session 13
  # (external_phantom_round12.json, pymust_round12.json, pymust_s13_val_round13.json).
  $P $L/external_phantom_probe.py $L/external_phantom_round14.json round14=$R14
  $P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round14.json round14=$R14
  $P $L/eval_frames_npz.py $L/pymust_frames_s13_val.npz $L/pymust_s13_val_round14.json round14=$R14
  $P $L/round14_choice.py $L/round14_choice.json
  echo "choice made $(date -Is)"
  T="data/sim_test_s22_l08.npz data/sim_test_s24_l08.npz data/sim_test_s25_l08.npz data/sim_test_s26_l08.npz data/sim_test_s27_l08.npz data/sim_test_s28_l08.npz"
  $P $L/multi_seed_test.py $L/l08_multi_seed_test.json round12=$R12 round14=$R14 -- $T
  $P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round14.json round14=$R14
  $P $L/multigrid_eval.py 93 20 $L/l08_multigrid_test_s93.json round12=$R12 round14=$R14
fi
echo "done ${STAGE} $(date -Is)"

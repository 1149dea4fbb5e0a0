#!/usr/bin/env bash
# Twenty-third training round (session 25, 2026-12-20, written at 11:15 before any run of it):
# round 22's next step. Round 22's centre-view choice (r18centre) failed two CI guards of the
# default file (filled-lumen phantoms at -10 ... -5 dB, pymust without grain matching); its
# last iteration (end22) passed them but not the val2 condition. This round: the centre-view
# fine-tune from round 18 (its student) again, with the filled-lumen phantom sets drawn twice
# (the guard that failed) and 2000 iterations (round 18's length), lr 1e-4 annealed over
# all of them, seed 0. Checkpoints of iterations 1000 and 1500 are kept beside the export
# and the end (a copy of checkpoint.pt each time it is replaced; the others are deleted).
# Candidates and choice rule: round23_eval.sh, written before any figure of this round.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v23
echo "start $(date -Is)"
mkdir -p $R/mean_teacher $R/ckpt
cp -n resources/models/venibot_semi_resnext_unet.safetensors $R/round18.safetensors
(
  last=""
  while [ ! -e $R/trained ]; do
    if [ -e $R/mean_teacher/checkpoint.pt ]; then
      m=$(stat -c %Y.%i $R/mean_teacher/checkpoint.pt)
      if [ "$m" != "$last" ]; then cp $R/mean_teacher/checkpoint.pt $R/ckpt/c_$(date +%s).pt && last=$m; fi
    fi
    sleep 5
  done
) &
$P $L/centre_view_train.py --data data/sim_train_s20.npz data/sim_train_s20.npz data/phantom_train_s30.npz data/multigrid_train_s40_v2.npz \
  data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz data/phantom_train_s31_fill.npz data/phantom_train_s32_fill.npz \
  --val data/sim_val2_s23.npz --threads 2 --no-progress --seed 0 \
  --method mean_teacher --augment robust --detect-weight 0.005 --select frame_dice \
  --init $R/round18.safetensors --init-role student \
  --lr-focal 1e-4 --budget 2000 --anneal-iters 2000 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/round23_raw.safetensors --fp16
touch $R/trained
wait
echo "trained $(date -Is)"
cp $R/mean_teacher/eval_log.csv $L/shipped_train_v23_eval_log.csv
for c in $R/ckpt/c_*.pt; do
  it=$($P -c "import sys, torch; print(int(torch.load(sys.argv[1], map_location='cpu', weights_only=True)['iteration']))" "$c")
  case $it in
    1000) $P $L/checkpoint_weights.py "$c" $R/mid1000_raw.safetensors ;;
    1500) $P $L/checkpoint_weights.py "$c" $R/mid1500_raw.safetensors ;;
  esac
  rm "$c"
done
$P $L/checkpoint_weights.py $R/mean_teacher/checkpoint.pt $R/end_raw.safetensors
echo "done $(date -Is)"

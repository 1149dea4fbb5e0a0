#!/usr/bin/env bash
# Twenty-fourth training round (session 25, written at 11:55 after round 23's figures were read,
# before any run of this one). Round 23's candidates failed on frames unlike the simulator's:
# each put a mask on the vein-free pymust frame, and failures + false positives rose on other
# pixel grids. This round: round 23's command (centre view, filled-lumen phantoms drawn twice,
# from round 18's student, lr 1e-4, seed 0) with the frame-level detection loss four times as
# heavy (--detect-weight 0.02, never varied before: it charges a whole frame for a false blob)
# and 1500 iterations annealed. The models of iterations 500 and 1000 are kept (copies of
# checkpoint.pt as it is replaced). Candidates and rule: round24_eval.sh, written before any
# figure of this round.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/shipped_v24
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
  --method mean_teacher --augment robust --detect-weight 0.02 --select frame_dice \
  --init $R/round18.safetensors --init-role student \
  --lr-focal 1e-4 --budget 1500 --anneal-iters 1500 --eval-every 250 --checkpoint-every 100 \
  --out $R/mean_teacher --export $R/round24_raw.safetensors --fp16
touch $R/trained
wait
echo "trained $(date -Is)"
cp $R/mean_teacher/eval_log.csv $L/shipped_train_v24_eval_log.csv
for c in $R/ckpt/c_*.pt; do
  it=$($P -c "import sys, torch; print(int(torch.load(sys.argv[1], map_location='cpu', weights_only=True)['iteration']))" "$c")
  case $it in
    500) $P $L/checkpoint_weights.py "$c" $R/mid500_raw.safetensors ;;
    1000) $P $L/checkpoint_weights.py "$c" $R/mid1000_raw.safetensors ;;
  esac
  rm "$c"
done
$P $L/checkpoint_weights.py $R/mean_teacher/checkpoint.pt $R/end_raw.safetensors
echo "done $(date -Is)"

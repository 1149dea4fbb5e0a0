#!/usr/bin/env bash
# Mid-run weights of a fine-tune round (sessions 25 and 27; shared by centre_view_round.sh and
# shipped_train_v25.sh). The trainer keeps one checkpoint.pt, replaced every --checkpoint-every.
#   bash docs/results/logs/keep_checkpoints.sh watch RUN_DIR &       # until RUN_DIR/trained exists
#   bash docs/results/logs/keep_checkpoints.sh extract RUN_DIR N...  # after training
# watch: a copy of RUN_DIR/mean_teacher/checkpoint.pt each time it is replaced (RUN_DIR/ckpt/).
# extract: the copies of iterations N become RUN_DIR/mid<N>_raw.safetensors and every copy is
# deleted; the last checkpoint becomes RUN_DIR/end_raw.safetensors.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
what=$1 R=$2; shift 2
case $what in
watch)
  mkdir -p "$R/ckpt"
  last=""
  while [ ! -e "$R/trained" ]; do
    if [ -e "$R/mean_teacher/checkpoint.pt" ]; then
      m=$(stat -c %Y.%i "$R/mean_teacher/checkpoint.pt")
      if [ "$m" != "$last" ]; then cp "$R/mean_teacher/checkpoint.pt" "$R/ckpt/c_$(date +%s).pt" && last=$m; fi
    fi
    sleep 5
  done
  ;;
extract)
  KEEP=" $* "
  for c in "$R"/ckpt/c_*.pt; do
    [ -e "$c" ] || continue
    it=$($P -c "import sys, torch; print(int(torch.load(sys.argv[1], map_location='cpu', weights_only=True)['iteration']))" "$c")
    if [[ $KEEP == *" $it "* ]]; then $P $L/checkpoint_weights.py "$c" "$R/mid${it}_raw.safetensors"; fi
    rm "$c"
  done
  $P $L/checkpoint_weights.py "$R/mean_teacher/checkpoint.pt" "$R/end_raw.safetensors"
  ;;
*)
  echo "usage: keep_checkpoints.sh watch|extract RUN_DIR [N...]" >&2
  exit 2
  ;;
esac

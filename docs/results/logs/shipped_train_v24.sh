#!/usr/bin/env bash
# Twenty-fourth training round (session 25, written at 11:44 after round 23's figures were read,
# before any run of this one). Round 23's candidates failed on frames unlike the simulator's:
# each put a mask on the vein-free pymust frame, and failures + false positives rose on other
# pixel grids. This round: round 23's command (centre view, filled-lumen phantoms drawn twice,
# from round 18's student, lr 1e-4, seed 0) with the frame-level detection loss four times as
# heavy (--detect-weight 0.02, never varied before: it charges a whole frame for a false blob)
# and 1500 iterations annealed. The models of iterations 500 and 1000 are kept (copies of
# checkpoint.pt as it is replaced). Candidates and rule: round24_eval.sh, written before any
# figure of this round.
# Its body is centre_view_round.sh, shared with the other round of session 25 (the two
# scripts were the same but for the arguments below; folded together after both had run).
set -euo pipefail
cd /work/main
bash docs/results/logs/centre_view_round.sh runs/shipped_v24 round24_raw 0.02 1500 500 1000
cp runs/shipped_v24/mean_teacher/eval_log.csv docs/results/logs/shipped_train_v24_eval_log.csv

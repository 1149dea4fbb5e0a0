#!/usr/bin/env bash
# Twenty-third training round (session 25, 2026-12-20, written at 11:04 before any run of it):
# round 22's next step. Round 22's centre-view choice (r18centre) failed two CI guards of the
# default file (filled-lumen phantoms at -10 ... -5 dB, pymust without grain matching); its
# last iteration (end22) passed them but not the val2 condition. This round: the centre-view
# fine-tune from round 18 (its student) again, with the filled-lumen phantom sets drawn twice
# (the guard that failed) and 2000 iterations (round 18's length), lr 1e-4 annealed over
# all of them, seed 0. Checkpoints of iterations 1000 and 1500 are kept beside the export
# and the end (a copy of checkpoint.pt each time it is replaced; the others are deleted).
# Candidates and choice rule: round23_eval.sh, written before any figure of this round.
# Its body is centre_view_round.sh, shared with the other round of session 25 (the two
# scripts were the same but for the arguments below; folded together after both had run).
set -euo pipefail
cd /work/main
bash docs/results/logs/centre_view_round.sh runs/shipped_v23 round23_raw 0.005 2000 1000 1500
cp runs/shipped_v23/mean_teacher/eval_log.csv docs/results/logs/shipped_train_v23_eval_log.csv

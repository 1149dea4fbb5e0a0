#!/usr/bin/env bash
# Fifth cross-validation run: the fourth run continued to twice its semi-supervised budget
# (supervised 1200 iterations as in run 4; every semi-supervised method 600 -> 1200). Run 4's
# fold directories are copied and each semi-supervised trainer resumes from its iteration-600
# checkpoint (same settings, constant lr, only the budget grows); the supervised rows are kept
# as recorded in run 4 (same checkpoints, 1200 iterations), the semi-supervised rows are
# re-evaluated at 1200. Same data, seed and configuration otherwise; two threads.
# Started in session 12 (2026-12-13, 22:4x) with nothing else training beside it.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
echo "start $(date -Is)"
for k in 1 2 3 4 5; do
  if [ ! -d runs/crossval_v5/fold$k ]; then
    mkdir -p runs/crossval_v5
    cp -r runs/crossval_v4/fold$k runs/crossval_v5/fold$k
    # keep only the supervised row: the semi-supervised rows are recomputed at the new budget
    .venv/bin/python - "$k" <<'PY'
import json, sys
p = f"runs/crossval_v5/fold{sys.argv[1]}/results.json"
d = json.load(open(p))
json.dump({"supervised": d["supervised"]}, open(p, "w"), indent=1)
PY
  fi
done
$V crossval --data data/sim_cv_s0.npz --sup-budget 1200 --budget 1200 --out runs/crossval_v5 --report docs/results/crossval_v5/crossval.md --threads 2 --no-progress
echo "done $(date -Is)"

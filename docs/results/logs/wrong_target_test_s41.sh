#!/usr/bin/env bash
# What the reject rule lets through on the six simulated test sets, through `venibot segment`
# as a user runs it (session 41): accepted vein frames, accepted vein-free frames and accepted
# masks off the vein (wrong targets). Needs data/sim_test_s{22,24..28}.npz:
#   for s in 22 24 25 26 27 28; do venibot dataset simulate --out data/sim_test_s$s.npz \
#       --volunteers 20 --frames 30 --labeled 20 --seed $s; done
#   bash docs/results/logs/wrong_target_test_s41.sh > docs/results/logs/wrong_target_test_s41.log
set -euo pipefail
cd "$(dirname "$0")/../../.."
out=$(mktemp -d)
for s in 22 24 25 26 27 28; do
  .venv/bin/venibot segment --source "data/sim_test_s$s.npz?fps=0" --output "$out/s$s.npz" \
    --report "$out/s$s.json" --no-progress 2>&1 | grep "scored against" | sed "s/^/s$s /"
done
.venv/bin/python - "$out" <<'PY'
import json, sys
keys = ("vein_frames", "vein_free_frames", "failures", "false_positives", "accepted", "false_accepts", "wrong_target_accepts")
tot = {k: 0 for k in keys}
for s in (22, 24, 25, 26, 27, 28):
    r = json.load(open(f"{sys.argv[1]}/s{s}.json"))
    for k in keys:
        tot[k] += r[k]
print("pooled:", ", ".join(f"{k} {v}" for k, v in tot.items()))
PY

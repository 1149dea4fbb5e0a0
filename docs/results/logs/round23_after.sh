#!/usr/bin/env bash
# After round23_eval.sh (session 25, run at 11:40, after its choice was read): condition (6)'s
# tests again with the opt-in simulator file's test fixed to name SIMULATOR_WEIGHTS (it found
# that file beside the rebound default and so failed for every file, round 18 included), and
# the two CI guards' counts for each candidate. Log: round23_after.log.
set -euo pipefail
cd /work/main
R=runs/shipped_v23
L=docs/results/logs
C="round18=$R/round18.safetensors round23=$R/round23.safetensors mid1000=$R/mid1000.safetensors mid1500=$R/mid1500.safetensors end23=$R/end23.safetensors"
bash $L/ci_tests_as_default.sh $L/ci_tests_round23_fixed.json $C
.venv/bin/python $L/ci_guards_round22.py $L/ci_guards_round23_candidates.json ${C#round18=$R/round18.safetensors }
echo done

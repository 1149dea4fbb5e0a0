#!/usr/bin/env bash
# The field survey's rule replayed on the committed records (session 41; no network):
#   bash docs/results/logs/field_survey_replay.sh
# -> field_survey_val_s41.log (the grid of field_survey_rule.md on the seed-61 sets) and
#    field_survey_heldout_s41.log (seed 62, read after no setting passed the rule).
set -euo pipefail
cd "$(dirname "$0")/../../.."
R=docs/results/logs/field_survey_s41
run() { PYTHONPATH=. .venv/bin/python docs/results/logs/field_survey_rule.py "$@"; }
V="1,1=$R/fov_base.json.gz 1,1=$R/fov_grid.json.gz 1.67,2=$R/fov_wide.json.gz 1.67,1=$R/fov_deep.json.gz"
V="$V 0.58,1=$R/fov_shallow.json.gz 1,0.67=$R/fov_narrow.json.gz"
H="1,1=$R/fov_base62.json.gz 1,1=$R/fov_grid62.json.gz 1.67,2=$R/fov_wide62.json.gz 1.67,1=$R/fov_deep62.json.gz"
H="$H 0.58,1=$R/fov_shallow62.json.gz 1.25,1.39=$R/fov_mid62.json.gz 2.08,2.64=$R/fov_vast62.json.gz"
for k in 16 30; do for m in 2 3 4; do for r in 1.25 1.5 2; do
  echo "== K $k margin $m ratio $r"
  run $V --frames "$k" --margin "$m" --ratio "$r"
done; done; done > docs/results/logs/field_survey_val_s41.log
for a in "16 3 1.5" "30 4 2"; do
  set -- $a
  echo "== K $1 margin $2 ratio $3"
  run $H --frames "$1" --margin "$2" --ratio "$3"
done > docs/results/logs/field_survey_heldout_s41.log

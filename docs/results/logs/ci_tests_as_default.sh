#!/usr/bin/env bash
# The CI's tests of the default weights file run with each candidate in its place (session 25).
#   bash docs/results/logs/ci_tests_as_default.sh OUT.json NAME=WEIGHTS ...
# Writes {name: {"passed": bool, "summary": pytest's last line}} (default_as.py rebinds the default).
set -uo pipefail
cd /work/main
out=$1; shift
TESTS="tests/segmentation/test_weights_shipped.py tests/segmentation/test_inference_engine.py tests/segmentation/test_frames_from_elsewhere.py tests/segmentation/test_cli_segment_npz.py tests/test_e2e_puncture.py"
rows=$(mktemp)
for spec in "$@"; do
  name=${spec%%=*}; path=${spec#*=}
  log=$(mktemp)
  VENIBOT_DEFAULT_AS=$path PYTHONPATH=docs/results/logs QT_QPA_PLATFORM=offscreen \
    .venv/bin/pytest -q -p default_as $TESTS -k "not golden and not names_resolve" -p no:cacheprovider >"$log" 2>&1
  rc=$?
  summary=$(grep -v "^$" "$log" | tail -1)
  grep -E "^(FAILED|ERROR)" "$log" | sed "s/^/$name: /"
  echo "$name rc=$rc $summary"
  printf '%s\t%s\t%s\n' "$name" "$rc" "$summary" >> "$rows"
  rm -f "$log"
done
.venv/bin/python - "$rows" "$out" <<'PY'
import json, sys
rows = [line.rstrip("\n").split("\t", 2) for line in open(sys.argv[1])]
report = {name: {"passed": rc == "0", "summary": summary} for name, rc, summary in rows}
with open(sys.argv[2], "w") as f:
    json.dump(report, f, indent=1)
PY
rm -f "$rows"

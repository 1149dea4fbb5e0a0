#!/usr/bin/env bash
# Session 29, after round 27's choice: its test errors by true lumen height (as
# errors_by_height_round18_test.sh did for round 18), pooled over the six test sets.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
T=$(mktemp -d)
for s in 22 24 25 26 27 28; do
  $P $L/errors_by_lumen_height.py runs/shipped_v27/round27.safetensors data/sim_test_s$s.npz $s $T/s$s.json
done
$P - "$T" <<'PY'
import json, sys
from pathlib import Path
sets = {p.stem: json.loads(p.read_text()) for p in sorted(Path(sys.argv[1]).glob("s*.json"))}
pooled = []
for i, band in enumerate(next(iter(sets.values()))["bands"]):
    row = {"band_mm": band["band_mm"]}
    for k in ("frames", "vein_frames", "false_positives", "misses"):
        row[k] = sum(s["bands"][i][k] for s in sets.values())
    pooled.append(row)
out = {"what": "errors_by_lumen_height.py on the six test sets, round 27 (runs/shipped_v27/round27.safetensors), "
       "engine int8; session 29, by errors_by_height_round27_test.sh", "pooled": pooled, "per_set": sets}
Path("docs/results/logs/errors_by_height_round27_test.json").write_text(json.dumps(out, indent=1))
for r in pooled:
    print(r)
PY

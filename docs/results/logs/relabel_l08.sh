#!/usr/bin/env bash
# Session 14 (2026-12-14): the label rule moves from "every lumen the probe resolves"
# (full height >= 0.54 mm) to "a lumen at least as tall as a 21G needle" (0.8 mm; the
# simulator's default during the experiment, `--min-lumen-mm 0.8` since: round 14 failed its
# choice rule and the default went back to 0.54 mm, docs/imaging-simulator.md). Chosen from model-free measurements only,
# before any network figure under it was read: the simulator's lumens turn darker than the
# tissue beside them, on average, at ~0.81 mm (lumen_height_contrast.json, session 11: mean
# contrast -7.0 at 0.66-0.77 mm, +1.2 at 0.77-0.88 mm; darker in 30 % and 53 % of the frames),
# and a target thinner than the needle cannot be cannulated.
# Every simulated set is re-simulated with its old seed and counts; the frames must be
# byte-identical to the old files (only the labels change); the old files stay as they are.
set -euo pipefail
cd /work/main
V=.venv/bin/venibot
P=.venv/bin/python
sim() {  # name volunteers labeled seed
  $V dataset simulate --out data/$1_l08.npz --volunteers $2 --frames 30 --labeled $3 --seed $4 --min-lumen-mm 0.8 --no-progress
  $P - data/$1.npz data/$1_l08.npz <<'PY'
import sys, numpy as np
a, b = np.load(sys.argv[1]), np.load(sys.argv[2])
assert np.array_equal(a["frames"], b["frames"]), "frames differ"
va, vb = a["masks"].reshape(len(a["masks"]), -1).any(1), b["masks"].reshape(len(b["masks"]), -1).any(1)
assert not (vb & ~va).any(), "a new label where there was none"
print(f"{sys.argv[2]}: frames identical; vein frames {va.sum()} -> {vb.sum()} of {len(va)}")
PY
}
echo "start $(date -Is)"
for s in 22 24 25 26 27 28; do sim sim_test_s$s 20 20 $s; done
sim sim_val2_s23 40 40 23
sim sim_train_s20 320 200 20
echo "done $(date -Is)"

"""Faint lumens through the int8 engine and through eager fp32, for three weights files.

Session 22. The plain-speckle frames of contrast_size_sweep.py (same seed) at 10 and 6 dB:
per lumen size, found / accepted / mean DSC of found masks, `openvino-int8` (the default
engine) against `torch-fp32`. Not a choice of anything; printed only. The log was written with
round 17 as the default and its full fine-tune shipped as `faint` (both withdrawn within the
session for round 18); the names in its lines are those: `default` = round 17 (wise25),
`faint` = round 17's `end`.

    .venv/bin/python docs/results/logs/faint_lumen_backends.py > docs/results/logs/faint_lumen_backends_s22.log
"""

import numpy as np
from contrast_size_sweep import CONTRASTS_DB, PER_CELL, SEMI_AXES, score, speckle_frame, summary

from app.segmentation.inference import Segmenter

rng = np.random.default_rng(2212)
cells = [(c, s, [speckle_frame(rng, c, s) for _ in range(PER_CELL)]) for c in CONTRASTS_DB for s in SEMI_AXES]
for w in ("runs/shipped_v17/round16.safetensors", "runs/shipped_v17/wise25.safetensors", "runs/shipped_v17/end.safetensors"):
    for be in ("auto", "torch-fp32"):
        seg = Segmenter(w, backend=be)
        out = []
        for c, s, fr in cells:
            if c not in (-10.0, -6.0):
                continue
            r = summary([score(seg, i, m) for i, m in fr])
            out.append((c, s, r["found"], r["accepted"], round(r["mean_dsc_found"] or 0, 2)))
        print(w.split("/")[-1], seg.snapshot().backend, out, flush=True)

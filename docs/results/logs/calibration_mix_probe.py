"""Does calibrating the int8 model on phantoms as well help faint lumens? (Session 22.)

The shipped 96 simulator calibration frames against those plus 48 phantoms (lumen_fill 0.6,
seed 4040): the 10 dB plain-speckle cells of contrast_size_sweep.py and the first 400 frames
of val2 (DSC over vein frames, false positives). Printed only.

    .venv/bin/python docs/results/logs/calibration_mix_probe.py > docs/results/logs/calibration_mix_probe_s22.log
"""

import numpy as np
from contrast_size_sweep import CONTRASTS_DB, PER_CELL, SEMI_AXES, score, speckle_frame, summary

from app.imaging.phantom import render_phantom
from app.segmentation.inference import Segmenter, default_calibration_frames
from app.segmentation.metrics import dice

rng = np.random.default_rng(2212)
cells = [(c, s, [speckle_frame(rng, c, s) for _ in range(PER_CELL)]) for c in CONTRASTS_DB for s in SEMI_AXES]
sim = default_calibration_frames()
prng = np.random.default_rng(4040)
ph = np.array([render_phantom(prng, lumen_fill=0.6)[0] for _ in range(48)])
d = np.load("data/sim_val2_s23.npz")
vf, vm = d["frames"][:400], d["masks"][:400]
for name, cal in (("sim96", sim), ("sim96+ph48", np.concatenate([sim, ph]))):
    seg = Segmenter("default", calibration_frames=cal)
    out = []
    for c, s, fr in cells:
        if c != -10.0:
            continue
        r = summary([score(seg, i, m) for i, m in fr])
        out.append((s, r["found"], r["accepted"], round(r["mean_dsc_found"] or 0, 2)))
    res = [seg.segment(f) for f in vf]
    vein = vm.reshape(len(vm), -1).any(1)
    dd = np.mean([dice(r.mask, m) if r.mask.any() else 0.0 for r, m, v in zip(res, vm, vein, strict=False) if v])
    fp = np.mean([r.mask.any() for r, v in zip(res, vein, strict=False) if not v])
    print(name, seg.snapshot().backend, out, f"val2[:400] DSC {dd:.4f} FP {fp:.3f}", flush=True)

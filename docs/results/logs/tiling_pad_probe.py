"""Smaller fields than the trained one: stretched (seen whole) against padded to one window (session 40).

    PYTHONPATH=. .venv/bin/python docs/results/logs/tiling_pad_probe.py FRAMES.npz ROW_MM,COL_MM stretch,reflect,replicate

The padded variants resample to the trained spacing, pad the short side (depth below, width on
both sides), segment, crop the probabilities back and post-process the crop: what
app/segmentation/tiling.py now does with ``replicate``. Results: tiling_merge_choice_s40.log.
"""

import sys

import cv2
import numpy as np

from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice
from app.segmentation.postprocess import postprocess
from app.segmentation.tiling import TRAINED_FIELD_MM

d = np.load(sys.argv[1])
fr, ms = d["frames"], d["masks"]
row_mm, col_mm = map(float, sys.argv[2].split(","))
seg = Segmenter()
h, w = fr.shape[1:]
rh = round(h * row_mm / (TRAINED_FIELD_MM[0] / 70))
rw = round(w * col_mm / (TRAINED_FIELD_MM[1] / 70))
for how in sys.argv[3].split(","):
    ds, miss, fp = [], 0, 0
    for f, m in zip(fr, ms, strict=True):
        if how == "stretch":
            mask = seg.segment(f).mask
        else:
            g = cv2.resize(
                f.astype(np.float32),
                (rw, rh),
                interpolation=cv2.INTER_AREA if rh <= h and rw <= w else cv2.INTER_LINEAR,
            )
            pb, pr = max(0, 70 - rh), max(0, 70 - rw)
            border = {"reflect": cv2.BORDER_REFLECT_101, "replicate": cv2.BORDER_REPLICATE}[how]
            gp = cv2.copyMakeBorder(g, 0, pb, pr // 2, pr - pr // 2, border)
            r = seg.segment(np.clip(gp, 0, 255).astype(np.uint8))
            p = r.probability[:rh, pr // 2 : pr // 2 + rw]
            p = cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR)
            mask = postprocess(p, seg.config).mask
        if m.any():
            ds.append(dice(mask, m))
            miss += not mask.any()
        else:
            fp += bool(mask.any())
    print(
        sys.argv[1].split("/")[-1],
        how,
        f"DSC {np.mean(ds):.3f} misses {miss}/{len(ds)} FP {fp}/{len(fr) - len(ds)}",
        flush=True,
    )

"""Every frame of a set segmented under each assumed field of view: the data behind the field survey.

    PYTHONPATH=. .venv/bin/python docs/results/logs/field_survey_probe.py FRAMES.npz OUT.json

For each of :data:`CANDIDATES` (the frame assumed to cover that multiple of the trained
24 x 14.4 mm field, depth x width; (1, 1) is the frame seen whole)
and each frame: was a vein found, was it accepted, its confidence, its DSC against the mask
(0 for a miss; vein-free frames: whether they were masked). Default weights, one
``Segmenter.segment`` per frame and candidate. The rule of the survey is then read off these
records by ``field_survey_rule.py``, without running the network again.
"""

import json
import sys
import time

import numpy as np

from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice
from app.segmentation.tiling import TRAINED_FIELD_MM

#: The fields tried, as multiples of the trained field (depth, width): steps of sqrt(2).
CANDIDATES = tuple((d, w) for d in (0.5, 0.71, 1.0, 1.41, 2.0, 2.83) for w in (0.71, 1.0, 1.41, 2.0))


def candidate_spacing(shape_hw, scale):
    """The pixel spacing (row, col) mm of a frame of ``shape_hw`` covering ``scale`` times the
    trained field; ``None`` for the trained field itself (the frame seen whole)."""
    if tuple(scale) == (1.0, 1.0):
        return None
    return (scale[0] * TRAINED_FIELD_MM[0] / shape_hw[0], scale[1] * TRAINED_FIELD_MM[1] / shape_hw[1])


def main(frames_path: str, out: str) -> None:
    data = np.load(frames_path)
    frames, masks = data["frames"], data["masks"]
    seg = Segmenter()
    records = {}
    t = time.time()
    for cand in CANDIDATES:
        rows = []
        for f, m in zip(frames, masks, strict=True):
            r = seg.segment(f, pixel_spacing_mm=candidate_spacing(f.shape[:2], cand))
            vein = bool(m.any())
            rows.append(
                [
                    int(r.has_vein),
                    int(r.accepted),
                    round(float(r.confidence), 4),
                    round(float(dice(r.mask > 0, m > 0)) if vein else -1.0, 4),
                    int(vein),
                ]
            )
        records[f"{cand[0]:g}x{cand[1]:g}"] = rows
        a = np.array(rows)
        v = a[:, 4] == 1
        print(
            f"{frames_path} {cand}: DSC {a[v, 3].mean():.3f} found {a[v, 0].mean():.3f} "
            f"accepted {a[v, 1].mean():.3f} | vein-free masked {a[~v, 0].mean():.3f} accepted {a[~v, 1].mean():.3f} "
            f"({time.time() - t:.0f} s)",
            flush=True,
        )
    with open(out, "w") as fh:
        json.dump({"frames": frames_path, "shape": list(frames.shape[1:3]), "records": records}, fh)


if __name__ == "__main__":
    main(*sys.argv[1:])

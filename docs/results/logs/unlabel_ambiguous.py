"""A simulated training set with its ambiguous frames moved to the unlabeled pool (round 27).

    .venv/bin/python docs/results/logs/unlabel_ambiguous.py IN.npz SEED LO_MM HI_MM OUT.npz

Re-simulates each frame's true lumen height (``errors_by_lumen_height.lumen_heights``: the
frames are checked to be the set's, byte for byte) and clears ``labeled`` on every frame whose
open lumen is ``LO_MM <= full height < HI_MM`` tall. Those frames keep their image and mask;
a mean-teacher run then uses them only through the consistency term, never as supervision
for either side of the 0.54 mm cut. Everything else is copied unchanged.
"""

import json
import sys

import numpy as np
from errors_by_lumen_height import lumen_heights

from app.imaging.dataset import load_dataset


def main(src: str, seed: str, lo: str, hi: str, out: str) -> None:
    ds = load_dataset(src)
    h = lumen_heights(ds, int(seed))
    band = (h >= float(lo)) & (h < float(hi))  # NaN (collapsed or no vein) is never in the band
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    labeled = arrays["labeled"].copy()
    moved = labeled & band
    labeled[moved] = False
    arrays["labeled"] = labeled
    np.savez(out, **arrays)
    vein = ds.masks.reshape(len(ds), -1).any(1)
    print(json.dumps({
        "source": src, "band_mm": [float(lo), float(hi)], "frames": len(ds),
        "labeled_before": int(ds.labeled.sum()), "moved_to_unlabeled": int(moved.sum()),
        "moved_vein_frames": int((moved & vein).sum()), "moved_vein_free_frames": int((moved & ~vein).sum()),
        "labeled_after": int(labeled.sum()),
    }))  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:])

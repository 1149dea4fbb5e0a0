"""Is a missed vein visible at all? Contrast of each vein frame's lumen against its surroundings.

    .venv/bin/python docs/results/logs/miss_contrast.py WEIGHTS OUT.json DATA.npz [...]

Per vein frame: ``cnr = (mean ring - mean lumen) / std ring`` on the 70 x 70 frame, the ring
being the mask dilated by 3 px minus the mask dilated by 1 px, and the lumen's area in
pixels; whether the engine (default back-end, primary role) found it. Reports the CNR and
area quantiles of found and missed frames, and the miss rate per CNR bin.
"""

import json
import sys

import cv2
import numpy as np
import torch

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter


def cnr(frame: np.ndarray, mask: np.ndarray) -> float:
    m = mask.astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    inner = cv2.dilate(m, k, iterations=1).astype(bool)
    outer = cv2.dilate(m, k, iterations=3).astype(bool)
    ring = outer & ~inner
    f = frame.astype(np.float64)
    if not ring.any() or not m.any():
        return float("nan")
    return float((f[ring].mean() - f[m.astype(bool)].mean()) / max(f[ring].std(), 1e-6))


def main(weights: str, out: str, *datasets: str) -> None:
    torch.set_num_threads(1)
    seg = Segmenter(weights)
    rows = []
    for d in datasets:
        ds = load_dataset(d)
        for f, m in zip(ds.frames, ds.masks, strict=True):
            if m.any():
                rows.append((cnr(f, m), int(m.sum()), bool(seg.segment(f).mask.any())))
    c = np.array([r[0] for r in rows])
    a = np.array([r[1] for r in rows])
    found = np.array([r[2] for r in rows])
    q = [0.1, 0.25, 0.5, 0.75, 0.9]
    report = {
        "weights": weights,
        "datasets": list(datasets),
        "n_vein_frames": len(rows),
        "n_missed": int((~found).sum()),
    }
    for name, sel in (("found", found), ("missed", ~found)):
        report[name] = {"cnr_quantiles": dict(zip(map(str, q), np.nanquantile(c[sel], q).round(3).tolist(), strict=True)),
                        "area_px_quantiles": dict(zip(map(str, q), np.quantile(a[sel], q).tolist(), strict=True))}  # fmt: skip
    bins = [-np.inf, 0.5, 1.0, 1.5, 2.0, 3.0, np.inf]
    report["miss_rate_by_cnr"] = {}
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        sel = (c >= lo) & (c < hi)
        if sel.any():
            report["miss_rate_by_cnr"][f"[{lo}, {hi})"] = {
                "n": int(sel.sum()),
                "miss_rate": float((~found[sel]).mean()),
            }
    print(json.dumps(report, indent=1))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

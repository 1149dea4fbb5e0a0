"""Would drawing the kept vein wider than the 0.5 level set raise DSC? Validation data only.

    .venv/bin/python docs/results/logs/grow_probe.py WEIGHTS DATA.npz OUT.json

Through the engine (default back-end, primary role), each frame's probability map at the
frame's size and the engine's mask are kept; variants redraw the mask offline. "grow t":
the engine's mask (found at 0.5, so failures and false positives do not change) joined by
every pixel with ``p >= t`` connected to it. Also reports predicted / true area over
detected frames (under- or over-segmentation).
"""

import json
import sys

import cv2
import numpy as np
import torch

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice


def grow(mask: np.ndarray, prob: np.ndarray, t: float) -> np.ndarray:
    if not mask.any():
        return mask
    n, lab = cv2.connectedComponents(((prob >= t) | (mask > 0)).astype(np.uint8), connectivity=8)
    keep = np.unique(lab[mask > 0])
    return np.isin(lab, keep[keep > 0]).astype(np.uint8)


def main(weights: str, dataset: str, out: str) -> None:
    torch.set_num_threads(1)
    ds = load_dataset(dataset)
    seg = Segmenter(weights)
    res = [seg.segment(f) for f in ds.frames]
    vein = ds.masks.reshape(len(ds), -1).any(1)
    found = np.array([r.mask.any() for r in res])
    report = {"weights": weights, "dataset": dataset, "role": seg.role,
              "failure_rate": float((vein & ~found).sum() / vein.sum()),
              "false_positive_rate": float((~vein & found).sum() / max((~vein).sum(), 1)), "variants": {}}  # fmt: skip
    for t in (None, 0.45, 0.4, 0.35, 0.3, 0.25):
        masks = [r.mask if t is None else grow(r.mask, r.probability, t) for r in res]
        d = [dice(m, g) for m, g, v in zip(masks, ds.masks, vein, strict=True) if v]
        det = [float(m.sum()) / g.sum() for m, g, v, f in zip(masks, ds.masks, vein, found, strict=True) if v and f]
        dd = [dice(m, g) for m, g, v, f in zip(masks, ds.masks, vein, found, strict=True) if v and f]
        name = "engine (0.5)" if t is None else f"grow {t}"
        report["variants"][name] = {"dice": float(np.mean(d)), "dice_detected": float(np.mean(dd)),
                                    "area_ratio_median": float(np.median(det)), "area_ratio_mean": float(np.mean(det))}  # fmt: skip
        print(name, {k: round(v, 4) for k, v in report["variants"][name].items()}, flush=True)
    print({k: v for k, v in report.items() if k != "variants"})
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

"""How dark and how large a lumen a weights file needs, on image models it was not built on.

Session 22 (2026-12-19). A user's simulator may draw a vein anechoic or only a few dB below
the tissue, small or large. Two probes, both through `Segmenter(weights)` (`backend="auto"`,
grain matching on), one frame at a time as the GUI runs it:

1. **plain speckle** (the image model of `tests/segmentation/test_frames_from_elsewhere.py`:
   Rayleigh speckle smoothed into grains, an elliptic lumen whose echo amplitude is scaled by
   the contrast, log compression to 50 dB) at 140 x 140 grey, lumen echo -26 … -3 dB against
   the tissue, lateral semi-axis 5-14 % of the frame width (axial 0.75 of it), 16 frames a
   cell, plus 60 vein-free frames;
2. **filled-lumen phantoms** (`app.imaging.phantom.render_phantom(lumen_fill=1.0)`, a seed no
   training set used): the family the round-16 fine-tune trained on, by the lumen's fill
   level (-25 … -5 dB power under the tissue around it).

Reading, fixed before any figure: per cell the share of vein frames where a vein is found,
the share accepted by the reject rule, mean DSC and centroid error over found frames; the
vein-free frames masked and accepted. No threshold is tuned on it. Added after the first
read of round 16 (the found masks at -10 dB were mostly wrong): the quality of the masks the
reject rule *accepted* (mean DSC, how many under DSC 0.5, the largest centroid error), the
figure that says whether the robot would have moved on a wrong mask.

    .venv/bin/python docs/results/logs/contrast_size_sweep.py OUT.json NAME=WEIGHTS [NAME=WEIGHTS ...]
"""

import json
import sys
import time

import cv2
import numpy as np

import app.imaging.phantom as phantom
from app.segmentation.inference import Segmenter

SIDE_PX = 140
CONTRASTS_DB = (-26.0, -14.0, -10.0, -6.0, -3.0)  # lumen echo amplitude against the tissue
SEMI_AXES = (0.05, 0.07, 0.10, 0.14)  # lateral semi-axis / frame width
PER_CELL = 16
VEIN_FREE = 60
PHANTOMS = 400
FILL_BINS_DB = ((-25, -20), (-20, -15), (-15, -10), (-10, -5))


def speckle_frame(rng: np.random.Generator, contrast_db: float | None, semi: float) -> tuple[np.ndarray, np.ndarray]:
    """One plain-speckle frame (uint8) and its lumen mask; ``contrast_db=None``: no lumen."""
    h = w = SIDE_PX
    yy, xx = np.mgrid[:h, :w]
    grain = cv2.GaussianBlur(rng.rayleigh(1.0, (h, w)), (0, 0), sigmaX=1.6, sigmaY=0.9)
    cy, cx = rng.uniform(0.35, 0.65) * h, rng.uniform(0.3, 0.7) * w
    a, b = semi * w, 0.75 * semi * w
    vein = ((xx - cx) / a) ** 2 + ((yy - cy) / b) ** 2 < 1
    if contrast_db is None:
        vein[:] = False
    envelope = grain * np.where(vein, 10 ** ((contrast_db or 0.0) / 20), 1.0)
    db = 20 * np.log10(envelope / envelope.max() + 1e-6)
    return np.clip((db + 50) / 50 * 255, 0, 255).astype(np.uint8), vein


def filled_phantom(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float | None]:
    """A phantom with a filled lumen and its fill level (dB power), ``None`` when vein-free."""
    img, mask, fill = phantom.render_phantom_with_fill(rng, lumen_fill=1.0)
    return img, mask.astype(bool), (10 * np.log10(fill) if fill is not None else None)


def score(seg: Segmenter, img: np.ndarray, truth: np.ndarray, centre: tuple[float, float] | None = None) -> dict:
    r = seg.segment(img)
    out = {"found": r.centroid_px is not None, "accepted": bool(r.accepted)}
    if out["found"] and truth.any():
        m = r.mask.astype(bool)
        out["dsc"] = float(2 * (m & truth).sum() / (m.sum() + truth.sum()))
        ys, xs = np.nonzero(truth)
        cx, cy = centre if centre is not None else (xs.mean(), ys.mean())
        out["error_px"] = float(np.hypot(r.centroid_px[0] - cx, r.centroid_px[1] - cy))
    return out


def summary(rows: list[dict]) -> dict:
    dsc = [r["dsc"] for r in rows if "dsc" in r]
    err = [r["error_px"] for r in rows if "error_px" in r]
    acc = [r for r in rows if r["accepted"] and "dsc" in r]
    return {
        "frames": len(rows),
        "found": sum(r["found"] for r in rows),
        "accepted": sum(r["accepted"] for r in rows),
        "mean_dsc_found": float(np.mean(dsc)) if dsc else None,
        "mean_centroid_error_px_found": float(np.mean(err)) if err else None,
        "mean_dsc_accepted": float(np.mean([r["dsc"] for r in acc])) if acc else None,
        "accepted_dsc_under_0_5": sum(r["dsc"] < 0.5 for r in acc),
        "max_centroid_error_px_accepted": max((r["error_px"] for r in acc), default=None),
    }


def main(out_path: str, *candidates: str) -> None:
    rng = np.random.default_rng(2212)
    cells = [(c, s, [speckle_frame(rng, c, s) for _ in range(PER_CELL)]) for c in CONTRASTS_DB for s in SEMI_AXES]
    free = [speckle_frame(rng, None, 0.1) for _ in range(VEIN_FREE)]
    prng = np.random.default_rng(9022)
    phantoms = [filled_phantom(prng) for _ in range(PHANTOMS)]
    record = {"script": "docs/results/logs/contrast_size_sweep.py", "side_px": SIDE_PX}
    for cand in candidates:
        name, weights = cand.split("=", 1)
        t0 = time.perf_counter()
        seg = Segmenter(weights)
        res = {"weights": weights, "backend": seg.snapshot().backend, "speckle": [], "phantom_fill": []}
        for c_db, semi, frames in cells:
            cell = summary([score(seg, img, m) for img, m in frames])
            res["speckle"].append({"contrast_db": c_db, "semi_axis_of_width": semi, **cell})
        res["speckle_vein_free"] = summary([score(seg, img, m) for img, m in free])
        scored = [(fill, score(seg, img, m)) for img, m, fill in phantoms if fill is not None]
        for lo, hi in FILL_BINS_DB:
            rows = [s for f, s in scored if lo <= f < hi]
            res["phantom_fill"].append({"fill_db": [lo, hi], **summary(rows)})
        res["phantom_vein_free"] = summary([score(seg, img, m) for img, m, fill in phantoms if fill is None])
        res["wall_s"] = round(time.perf_counter() - t0, 1)
        record[name] = res
        print(name, json.dumps(res), flush=True)
    with open(out_path, "w") as f:
        json.dump(record, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

"""Are the missed veins visible? Same-depth contrast and a montage of missed frames.

    .venv/bin/python docs/results/logs/miss_visibility.py WEIGHTS OUT.json OUT.png DATA.npz [...]

``miss_contrast.py`` measured each lumen against a ring 1-3 px around it. For a lumen two or
three rows tall that ring is mostly the lumen's own blurred edge and, for veins lying on the
fascia, the bright fascia line, so it understates what the eye sees. Here the reference is
**lateral**: the same rows as the lumen, in two boxes left and right of it (each as wide as
the lumen, starting 2 px from it), i.e. tissue at the same depth. Per vein frame:
``lateral_cnr = (mean side - mean lumen) / std side``, the lumen's height and width in
pixels, the largest vein probability inside the true mask, and whether the engine
(default back-end, primary role) found the vein. The montage shows up to 24 missed frames
(6 per row, each set's misses in order, at most 4 per set), the frame above and the true
outline (red) below.
"""

import json
import sys

import cv2
import numpy as np
import torch

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter

GAP_PX = 2
SCALE = 4


def lateral_cnr(frame: np.ndarray, mask: np.ndarray) -> float:
    rows = np.where(mask.any(1))[0]
    cols = np.where(mask.any(0))[0]
    w = cols[-1] - cols[0] + 1
    r0, r1 = rows[0], rows[-1] + 1
    f = frame.astype(np.float64)
    left = f[r0:r1, max(0, cols[0] - GAP_PX - w) : max(0, cols[0] - GAP_PX)]
    right = f[r0:r1, cols[-1] + 1 + GAP_PX : cols[-1] + 1 + GAP_PX + w]
    side = np.concatenate([left.ravel(), right.ravel()])
    if side.size < 4:
        return float("nan")
    return float((side.mean() - f[mask > 0].mean()) / max(side.std(), 1e-6))


def tile(frame: np.ndarray, mask: np.ndarray) -> np.ndarray:
    size = (frame.shape[1] * SCALE, frame.shape[0] * SCALE)
    big = cv2.cvtColor(cv2.resize(frame, size, interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR)
    outlined = big.copy()
    m = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(outlined, contours, -1, (0, 0, 255), 1)
    return np.vstack([big, outlined, np.zeros((6, size[0], 3), np.uint8)])


def main(weights: str, out_json: str, out_png: str, *datasets: str) -> None:
    torch.set_num_threads(1)
    seg = Segmenter(weights)
    rows, tiles = [], []
    for d in datasets:
        ds = load_dataset(d)
        shown = 0
        for f, m in zip(ds.frames, ds.masks, strict=True):
            if not m.any():
                continue
            r = seg.segment(f)
            found = bool(r.mask.any())
            h = int(m.any(1).sum())
            w = int(m.any(0).sum())
            rows.append((lateral_cnr(f, m), h, w, float(r.probability[m > 0].max()), found))
            if not found and shown < 4 and len(tiles) < 24:
                tiles.append(tile(f, m))
                shown += 1
    c, h, w, p, found = (np.array(x) for x in zip(*rows, strict=True))
    found = found.astype(bool)
    q = [0.1, 0.25, 0.5, 0.75, 0.9]

    def quant(x: np.ndarray) -> dict:
        return dict(zip(map(str, q), np.nanquantile(x, q).round(3).tolist(), strict=True))

    report = {"weights": weights, "datasets": list(datasets), "n_vein_frames": len(rows),
              "n_missed": int((~found).sum())}  # fmt: skip
    for name, sel in (("found", found), ("missed", ~found)):
        report[name] = {
            "lateral_cnr_quantiles": quant(c[sel]),
            "height_px_quantiles": quant(h[sel]),
            "width_px_quantiles": quant(w[sel]),
            "max_probability_in_mask_quantiles": quant(p[sel]),
        }
    report["miss_rate_by_height_px"] = {
        str(k): {"n": int((h == k).sum()), "miss_rate": float((~found[h == k]).mean())}
        for k in range(1, 8)
        if (h == k).any()
    }
    report["miss_rate_by_lateral_cnr"] = {}
    bins = [-np.inf, 0.5, 1.0, 1.5, 2.0, 3.0, np.inf]
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        sel = (c >= lo) & (c < hi)
        if sel.any():
            report["miss_rate_by_lateral_cnr"][f"[{lo}, {hi})"] = {"n": int(sel.sum()),
                                                                  "miss_rate": float((~found[sel]).mean())}  # fmt: skip
    print(json.dumps(report, indent=1))
    with open(out_json, "w") as fh:
        json.dump(report, fh, indent=1)
    if tiles:
        while len(tiles) % 6:
            tiles.append(np.zeros_like(tiles[0]))
        grid = np.vstack([np.hstack(tiles[i : i + 6]) for i in range(0, len(tiles), 6)])
        cv2.imwrite(out_png, grid)


if __name__ == "__main__":
    main(*sys.argv[1:])

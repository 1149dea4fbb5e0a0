"""How the windows of app/segmentation/tiling.py are merged: the variants of session 40.

    PYTHONPATH=. .venv/bin/python docs/results/logs/tiling_merge_probe.py FRAMES.npz ROW_MM,COL_MM VARIANTS

VARIANTS, comma-separated: tent0.1, tent0.01, tent0.001 (a blend weighted by a tent from 1 at a
window's centre to the given weight at its edge; the first version), max, nearest (the adopted
``tiling.merge``). Default weights; one ``Segmenter.segment`` per frame; prints DSC over vein
frames (a miss scores 0), misses and masked vein-free frames. Results: tiling_merge_choice_s40.log.
"""

import sys

import numpy as np

import app.segmentation.inference as inference
from app.segmentation.metrics import dice
from app.segmentation.tiling import merge as nearest


def tent(edge: float):
    def blend(plan, maps):
        (wh, ww) = plan.window_hw
        ramp = [1.0 - (1.0 - edge) * np.abs(2.0 * (np.arange(n) + 0.5) / n - 1.0) for n in (wh, ww)]
        weight = np.outer(*ramp).astype(np.float32)
        total, norm = np.zeros(plan.resampled_hw, np.float32), np.zeros(plan.resampled_hw, np.float32)
        for (r, c), m in zip(plan.origins, maps, strict=True):
            total[r : r + wh, c : c + ww] += weight * m
            norm[r : r + wh, c : c + ww] += weight
        return total / np.maximum(norm, 1e-6)

    return blend


def maximum(plan, maps):
    wh, ww = plan.window_hw
    out = np.zeros(plan.resampled_hw, np.float32)
    for (r, c), m in zip(plan.origins, maps, strict=True):
        out[r : r + wh, c : c + ww] = np.maximum(out[r : r + wh, c : c + ww], m)
    return out


VARIANTS = {"tent0.1": tent(0.1), "tent0.01": tent(0.01), "tent0.001": tent(0.001), "max": maximum, "nearest": nearest}


def main(frames_path: str, spacing: str, variants: str) -> None:
    data = np.load(frames_path)
    frames, masks = data["frames"], data["masks"]
    sp = tuple(float(v) for v in spacing.split(","))
    seg = inference.Segmenter()
    for name in variants.split(","):
        inference.merge = VARIANTS[name]
        dsc, misses, fp, veins, free = [], 0, 0, 0, 0
        for f, m in zip(frames, masks, strict=True):
            r = seg.segment(f, pixel_spacing_mm=sp)
            if m.any():
                veins += 1
                dsc.append(dice(r.mask, m))
                misses += r.centroid_px is None
            else:
                free += 1
                fp += r.centroid_px is not None
        print(
            f"{frames_path.split('/')[-1]} {name} DSC {np.mean(dsc):.3f} misses {misses}/{veins} FP {fp}/{free}",
            flush=True,
        )


if __name__ == "__main__":
    main(*sys.argv[1:])

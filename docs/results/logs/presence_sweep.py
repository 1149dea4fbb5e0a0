"""The engine on one dataset over a grid of presence thresholds, per weights file (session 24).

    .venv/bin/python docs/results/logs/presence_sweep.py DATA.npz OUT.json NAME=WEIGHTS ...

Each file through ``Segmenter`` as the CLI runs it (primary role, default back-end, the
file's field of view), its post-processing with ``presence_threshold`` set to each value of
:data:`GRID` in turn (0: off). Per file and threshold: DSC, failures, false positives,
centroid error over detected frames and the frame DSC; then the **pick**: the smallest
threshold at which false positives are at most ``FP_TARGET`` (the largest of the grid when
none is), the rule of round 22.
"""

import dataclasses
import json
import sys

import numpy as np
import torch

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import evaluate
from app.segmentation.training import frame_dice

GRID = (0.0, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9)
FP_TARGET = 0.02


def score(seg: Segmenter, ds) -> dict:
    n = len(ds)
    pred = np.zeros(ds.masks.shape, np.uint8)
    cent = np.full((n, 2), np.nan)
    for i in range(n):
        r = seg.segment(ds.frames[i])
        pred[i] = r.mask
        if r.centroid_px is not None:
            cent[i] = r.centroid_px
    o = evaluate(pred, ds.masks, ds.volunteer, pred_centroids_px=cent,
                 true_centroids_px=np.asarray(ds.centroid_px, np.float64)).overall  # fmt: skip
    r = {"dice": o.dice.mean, "failure_rate": o.failure_rate, "false_positive_rate": o.false_positive_rate,
         "centroid_error_detected_px": o.centroid_error_detected_px.mean,
         "n_vein_frames": o.n_vein_frames, "n_vein_free_frames": o.n_vein_free_frames}  # fmt: skip
    r["frame_dice"] = frame_dice(r)
    return r


def main(data: str, out: str, *specs: str) -> None:
    torch.set_num_threads(1)
    ds = load_dataset(data)
    report: dict = {"data": data, "grid": list(GRID), "fp_target": FP_TARGET, "files": {}}
    for spec in specs:
        name, path = spec.split("=", 1)
        seg = Segmenter(path, backend="auto")
        base = seg.config
        rows = {}
        for t in GRID:
            seg.config = dataclasses.replace(base, presence_threshold=t)
            rows[str(t)] = r = score(seg, ds)
            print(f"{name:12s} {seg.field_of_view:6s} presence {t:4.2f}: DSC {r['dice']:.4f} failures {r['failure_rate']:.2%} "
                  f"FP {r['false_positive_rate']:.2%} frame DSC {r['frame_dice']:.4f}", flush=True)  # fmt: skip
        ok = [t for t in GRID if rows[str(t)]["false_positive_rate"] <= FP_TARGET]
        pick = min(ok) if ok else max(GRID)
        report["files"][name] = {"weights": path, "backend": seg.backend.value, "field_of_view": seg.field_of_view,
                                 "results": rows, "pick": pick}  # fmt: skip
        print(f"{name}: pick presence {pick}", flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

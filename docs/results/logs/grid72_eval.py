"""Score weights files with the network fed 64 x 64 or 72 x 72 frames (session 24, a probe).

    .venv/bin/python docs/results/logs/grid72_eval.py OUT.json NAME=WEIGHTS@GRID ... -- DATA.npz ...

Eager fp32, each file's primary role, the frame resized to GRID x GRID exactly as in
training (``resize_frames``), the probability resized back to the frame and the shipped
post-processing at the frame's size. GRID ``crop64`` (added after the grid-72 figures were
read) feeds the centre 64 x 64 of the frame at its own scale instead, the probability
outside the crop 0. Reported per file, pooled over the DATA sets: DSC,
failure and false-positive rates at the shipped threshold, then with a presence threshold
(the kept mask dropped unless its peak probability reaches t): the trade each file offers
between missed veins and false positives, so files are compared along it, not at one point.
"""

import json
import sys

import numpy as np
import torch

from app.segmentation.augment import resize_frames, upsample_probabilities
from app.segmentation.metrics import score_frames, summarize
from app.segmentation.model import vein_probability
from app.segmentation.postprocess import DEFAULT_CONFIG, postprocess
from app.segmentation.weights import load_models

PRESENCE = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9)


def probabilities(model: torch.nn.Module, frames: np.ndarray, grid: str, batch: int = 50) -> np.ndarray:
    if grid == "crop64":
        n, h, w = frames.shape
        top, left = (h - 64) // 2, (w - 64) // 2
        out = np.zeros(frames.shape, np.float32)
        out[:, top : top + 64, left : left + 64] = probabilities(
            model, frames[:, top : top + 64, left : left + 64], "64"
        )
        return out
    grid_px = int(grid)
    out = []
    with torch.inference_mode():
        for i in range(0, frames.shape[0], batch):
            x = resize_frames(frames[i : i + batch], size_px=grid_px)
            p = vein_probability(model(x))
            out.append(upsample_probabilities(p, tuple(frames.shape[1:])).numpy())
    return np.clip(np.concatenate(out), 0.0, 1.0)


def score(masks: np.ndarray, truth: np.ndarray) -> dict:
    s = summarize(score_frames(masks, truth)).to_dict()
    return {
        "dice": s["dice"]["mean"],
        "failure_rate": s["failure_rate"],
        "false_positive_rate": s["false_positive_rate"],
        "centroid_error_detected_px": s["centroid_error_detected_px"]["mean"],
    }


def main(out: str, *args: str) -> None:
    torch.set_num_threads(2)
    split = args.index("--")
    specs, sets = args[:split], args[split + 1 :]
    data = [np.load(p) for p in sets]
    frames = np.concatenate([d["frames"] for d in data])
    truth = np.concatenate([d["masks"] for d in data])
    report = {
        "sets": list(sets),
        "n_frames": int(frames.shape[0]),
        "n_vein_frames": int(truth.any((1, 2)).sum()),
        "files": {},
    }
    for spec in specs:
        name, _, rest = spec.partition("=")
        path, _, grid = rest.partition("@")
        models = load_models(path)
        model = models[next(iter(models))].eval()
        prob = probabilities(model, frames, grid)
        masks = np.zeros_like(truth)
        peak = np.zeros(frames.shape[0])
        for i in range(frames.shape[0]):
            masks[i] = postprocess(prob[i], DEFAULT_CONFIG, contact=1.0).mask
            peak[i] = float(prob[i][masks[i] > 0].max()) if masks[i].any() else 0.0
        rows = {f"presence {t}": score(masks * (peak >= t)[:, None, None], truth) for t in PRESENCE}
        report["files"][name] = {"weights": path, "grid": grid, "results": rows}
        for k, r in rows.items():
            print(
                f"{name:10s} @{grid} {k:13s} DSC {r['dice']:.4f}  failures {r['failure_rate']:.4f}  FP {r['false_positive_rate']:.4f}",
                flush=True,
            )
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

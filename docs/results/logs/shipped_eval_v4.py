"""Score a weights file on a labeled dataset through the inference engine, with a breakdown.

Writes JSON: the engine figures (``evaluate_weights``) per role and back-end, the same chain
fed the truth itself (the ceiling of the post-processing path), and DSC / failure rate by
simulator condition and by lumen height (rows the true mask spans).

    .venv/bin/python docs/results/logs/shipped_eval_v4.py WEIGHTS DATASET OUT.json
"""

import json
import sys

import numpy as np
import torch

from app.imaging.dataset import load_dataset
from app.segmentation import augment as aug
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice
from app.segmentation.postprocess import postprocess
from app.segmentation.training import evaluate_weights


def rows_spanned(mask: np.ndarray) -> int:
    r = np.nonzero(mask.any(1))[0]
    return int(r.max() - r.min() + 1) if r.size else 0


def breakdown(pred: np.ndarray, ds) -> dict:
    vein = ds.masks.reshape(len(ds.masks), -1).any(1)
    span = np.array([rows_spanned(m) for m in ds.masks])
    groups = {f"condition {name}": vein & (ds.condition == c) for c, name in enumerate(ds.condition_names)}
    groups.update({"lumen 1-2 rows": vein & (span <= 2), "lumen >= 3 rows": vein & (span >= 3)})
    out = {}
    for name, sel in groups.items():
        idx = np.nonzero(sel)[0]
        if idx.size:
            d = [dice(pred[i], ds.masks[i]) for i in idx]
            out[name] = {"n": int(idx.size), "dice": float(np.mean(d)),
                         "failure_rate": float(np.mean([not pred[i].any() for i in idx]))}  # fmt: skip
    return out


def engine_masks(weights: str, ds, role: str, backend: str) -> np.ndarray:
    seg = Segmenter(weights, backend=backend, role=role)
    return np.stack([seg.segment(f).mask for f in ds.frames])


def truth_through_chain(ds) -> np.ndarray:
    # The truth resampled to 64 x 64 exactly like a training target: what a perfect network outputs.
    soft = aug.resize_masks(ds.masks).numpy()[:, 0]
    up = aug.upsample_probabilities(torch.from_numpy(soft), ds.masks.shape[1:]).numpy()
    return np.stack([postprocess(p).mask for p in up])


def main(weights: str, dataset: str, out: str) -> None:
    torch.set_num_threads(1)
    ds = load_dataset(dataset)
    report = {"weights": weights, "dataset": dataset, "engine": {}, "breakdown": {}}
    for backend in ("torch-fp32", "openvino-int8"):
        for role in ("teacher", "student"):
            key = f"{role} {backend}"
            report["engine"][key] = evaluate_weights(weights, dataset, role=role, backend=backend)
            report["breakdown"][key] = breakdown(engine_masks(weights, ds, role, backend), ds)
            print(key, json.dumps({k: report["engine"][key][k] for k in ("dice", "failure_rate",
                  "centroid_error_detected_px", "false_positive_rate", "acceptance_rate")}), flush=True)  # fmt: skip
    truth = truth_through_chain(ds)
    vein = ds.masks.reshape(len(ds.masks), -1).any(1)
    report["truth_through_chain"] = {
        "dice": float(np.mean([dice(truth[i], ds.masks[i]) for i in np.nonzero(vein)[0]])),
        "failure_rate": float(np.mean([not truth[i].any() for i in np.nonzero(vein)[0]])),
        "breakdown": breakdown(truth, ds),
    }
    print("truth through the chain", json.dumps(report["truth_through_chain"]["dice"]),
          report["truth_through_chain"]["failure_rate"])  # fmt: skip
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:4])

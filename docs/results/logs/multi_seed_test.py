"""Score weights files on several fresh test populations through the engine (int8, primary role).

    .venv/bin/python docs/results/logs/multi_seed_test.py OUT.json NAME=WEIGHTS [...] -- DATA.npz [...]

Per file and dataset: the engine figures (``evaluate_weights``, the default back-end and
role, as ``venibot segment`` runs it), plus the misses per volunteer (one hard volunteer can
hold most of a 20-volunteer set's misses). Pooled over the datasets: frame-weighted DSC,
failure rate, false-positive rate, and the spread of the per-dataset failure rates.
"""

import json
import sys

import numpy as np
import torch

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter
from app.segmentation.training import evaluate_weights

KEYS = ("dice", "failure_rate", "centroid_error_detected_px", "false_positive_rate", "acceptance_rate",
        "false_accept_rate", "n_vein_frames", "n_vein_free_frames")  # fmt: skip


def misses_per_volunteer(weights: str, dataset: str) -> dict:
    ds = load_dataset(dataset)
    seg = Segmenter(weights)
    found = np.array([seg.segment(f).mask.any() for f in ds.frames])
    vein = ds.masks.reshape(len(ds), -1).any(1)
    miss = vein & ~found
    per = {int(v): int((miss & (ds.volunteer == v)).sum()) for v in np.unique(ds.volunteer)}
    return {k: n for k, n in per.items() if n}


def main(out: str, *args: str) -> None:
    torch.set_num_threads(1)
    cut = args.index("--")
    candidates = [a.split("=", 1) for a in args[:cut]]
    datasets = list(args[cut + 1 :])
    report = {"datasets": datasets, "files": {}}
    for name, weights in candidates:
        rows = {}
        for d in datasets:
            r = evaluate_weights(weights, d, backend="openvino-int8")
            rows[d] = {k: r[k] for k in KEYS} | {
                "role": r["role"],
                "misses_per_volunteer": misses_per_volunteer(weights, d),
            }
            print(
                name,
                d,
                json.dumps({k: round(rows[d][k], 4) for k in KEYS[:4]}),
                rows[d]["misses_per_volunteer"],
                flush=True,
            )
        nv = np.array([rows[d]["n_vein_frames"] for d in datasets])
        nf = np.array([rows[d]["n_vein_free_frames"] for d in datasets])
        fr = np.array([rows[d]["failure_rate"] for d in datasets])
        pooled = {
            "dice": float(np.sum(nv * [rows[d]["dice"] for d in datasets]) / nv.sum()),
            "failure_rate": float(np.sum(nv * fr) / nv.sum()),
            "false_positive_rate": float(np.sum(nf * [rows[d]["false_positive_rate"] for d in datasets]) / nf.sum()),
            "centroid_error_detected_px": float(np.mean([rows[d]["centroid_error_detected_px"] for d in datasets])),
            "failure_rate_per_set_min_max": [float(fr.min()), float(fr.max())],
            "n_vein_frames": int(nv.sum()),
            "n_vein_free_frames": int(nf.sum()),
        }
        report["files"][name] = {"weights": weights, "per_dataset": rows, "pooled": pooled}
        print(name, "POOLED", json.dumps(pooled), flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

"""Probe: does averaging the network's output over the frame and its mirror image move the trade?

    .venv/bin/python docs/results/logs/flip_average_probe.py OUT.json WEIGHTS DATA.npz [...]

For each dataset, two passes of the same :class:`Segmenter` (default back-end and role, as
``venibot segment`` runs it): ``plain``, and ``flip_mean``, where the network's probability
map is the mean of its map on the frame and the mirrored map on the left-right mirrored
frame (the training draws that flip half the time, so both views are in distribution). The
post-processing and reject rule are unchanged. Figures as ``evaluate_weights``: DSC over vein
frames, failure rate, false-positive rate on vein-free frames, centroid error (detected).

Rule, written before any figure (session 28): run on the validation set ``sim_val2_s23``
first. ``flip_mean`` pays if, against ``plain`` there, it has no more misses, no more false
positives, a DSC at most 0.002 lower, and fewer misses + false positives in all. The six test
sets are run after that verdict, for the record, whatever it is.
"""

import json
import sys

import numpy as np
from probe_figures import figures

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter
from app.segmentation.training import segment_frames


def flip_mean(runner):
    def run(batch: np.ndarray) -> np.ndarray:
        mirrored = np.ascontiguousarray(batch[..., ::-1])
        return 0.5 * (runner(batch) + runner(mirrored)[..., ::-1])

    return run


def score(seg: Segmenter, ds) -> dict:
    return figures(ds, *segment_frames(seg, ds.frames))


def main(out: str, weights: str, *datasets: str) -> None:
    seg = Segmenter(weights)
    plain = seg._runner
    report = {"weights": weights, "backend": seg.backend.value, "role": seg.role, "datasets": {}}
    for d in datasets:
        ds = load_dataset(d)
        rows = {}
        for name, runner in (("plain", plain), ("flip_mean", flip_mean(plain))):
            seg._runner = runner
            rows[name] = score(seg, ds)
            print(d, name, json.dumps({k: v for k, v in rows[name].items() if k != "missed_frames"}), flush=True)
        report["datasets"][d] = rows
    pooled = {}
    for name in ("plain", "flip_mean"):
        rs = [report["datasets"][d][name] for d in datasets]
        nv = sum(r["n_vein_frames"] for r in rs)
        nf = sum(r["n_vein_free_frames"] for r in rs)
        pooled[name] = {
            "dice": sum(r["dice"] * r["n_vein_frames"] for r in rs) / nv,
            "misses": sum(r["misses"] for r in rs), "failure_rate": sum(r["misses"] for r in rs) / nv,
            "false_positives": sum(r["false_positives"] for r in rs),
            "false_positive_rate": sum(r["false_positives"] for r in rs) / max(nf, 1),
            "n_vein_frames": nv, "n_vein_free_frames": nf,
        }  # fmt: skip
        print("POOLED", name, json.dumps(pooled[name]), flush=True)
    report["pooled"] = pooled
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

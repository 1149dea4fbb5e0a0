"""Sweep the binarisation threshold of the post-processing on a (validation) dataset.

The paper binarises without naming a threshold; this picks it on validation data only.

    .venv/bin/python docs/results/logs/threshold_sweep.py WEIGHTS DATASET OUT.json [t1,t2,...]
"""

import json
import sys
from dataclasses import replace

import torch

from app.segmentation.postprocess import DEFAULT_CONFIG
from app.segmentation.training import evaluate_weights

KEYS = ("dice", "failure_rate", "centroid_error_detected_px", "false_positive_rate", "acceptance_rate",
        "false_accept_rate")  # fmt: skip


def main(weights: str, dataset: str, out: str, thresholds: str = "0.3,0.35,0.4,0.45,0.5,0.55") -> None:
    torch.set_num_threads(1)
    report = {"weights": weights, "dataset": dataset, "rows": []}
    for role in ("teacher", "student"):
        for t in (float(x) for x in thresholds.split(",")):
            r = evaluate_weights(weights, dataset, role=role, backend="torch-fp32",
                                 postprocess_config=replace(DEFAULT_CONFIG, threshold=t))  # fmt: skip
            row = {"role": role, "threshold": t, **{k: r[k] for k in KEYS}}
            report["rows"].append(row)
            print(json.dumps(row), flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:5])

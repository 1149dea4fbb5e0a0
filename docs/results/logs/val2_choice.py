"""The default-file choice rule of round 8, on validation only (data/sim_val2_s23.npz).

Each candidate is scored through the engine as the CLI runs it (primary role, default
back-end); the four targets are DSC >= 0.90, failures <= 1 %, centroid error over detected
frames <= 1.5 px, false positives <= 2 %. Most targets met wins; ties go to the frame DSC.

    .venv/bin/python docs/results/logs/val2_choice.py OUT.json NAME=WEIGHTS [NAME=WEIGHTS ...]

``VAL2_DATA=data/sim_val2_s23_l08.npz`` scores the same frames under the 0.8 mm label rule
(session 14, ``relabel_l08.sh``).
"""

import json
import os
import sys

import torch

from app.segmentation.training import evaluate_weights, frame_dice

DATASET = os.environ.get("VAL2_DATA", "data/sim_val2_s23.npz")


def targets_met(r: dict) -> int:
    return sum([r["dice"] >= 0.90, r["failure_rate"] <= 0.01, r["centroid_error_detected_px"] <= 1.5,
                r["false_positive_rate"] <= 0.02])  # fmt: skip


def main(out: str, *candidates: str) -> None:
    torch.set_num_threads(1)
    report: dict = {"dataset": DATASET}
    for c in candidates:
        name, weights = c.split("=", 1)
        r = evaluate_weights(weights, DATASET, backend="auto")
        r["frame_dice"] = frame_dice(r)
        r["targets_met"] = targets_met(r)
        report[name] = r
        print(f"{name}: DSC {r['dice']:.4f}, failures {r['failure_rate']:.2%}, centroid {r['centroid_error_detected_px']:.2f} px, "
              f"FP {r['false_positive_rate']:.2%}, frame DSC {r['frame_dice']:.4f}, targets met {r['targets_met']}", flush=True)  # fmt: skip
    best = max((k for k in report if k != "dataset"), key=lambda k: (report[k]["targets_met"], report[k]["frame_dice"]))
    report["choice"] = best
    print("choice:", best)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

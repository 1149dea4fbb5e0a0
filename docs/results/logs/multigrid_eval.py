"""Weights files on frames rendered on other pixel grids, segmented at their own size.

    .venv/bin/python docs/results/logs/multigrid_eval.py SEED VOLUNTEERS OUT.json NAME=WEIGHTS [...]

Grids 140x140, 256x256, 80x48, 128x96, 200x150 (``native_size_probe.render``, each with its own
labels), through ``open_source`` and ``Segmenter.segment_stream(native=True)`` as ``venibot
segment`` runs them; int8 engine, primary role. Per grid and averaged over the grids: DSC,
failure rate, false-positive rate.
"""

import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from native_size_probe import render, score

from app.imaging.sources import open_source
from app.segmentation.inference import Segmenter

GRIDS = ("140x140", "256x256", "80x48", "128x96", "200x150")


def main(seed: str, volunteers: str, out: str, *named: str) -> None:
    torch.set_num_threads(1)
    weights = dict(arg.split("=", 1) for arg in named)
    segmenters = {n: Segmenter(None if w == "default" else w, backend="openvino-int8") for n, w in weights.items()}
    report: dict = {"seed": int(seed), "volunteers": int(volunteers), "weights": weights, "results": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for grid in GRIDS:
            rows, cols = map(int, grid.split("x"))
            frames, masks = render(int(seed), int(volunteers), rows, cols)
            path = Path(tmp) / f"{grid}.npz"
            np.savez(path, frames=frames, masks=masks)
            for name, seg in segmenters.items():
                with open_source(path, fps=0) as src:
                    pred = [r.mask for _, r in seg.segment_stream(src, native=True)]
                report["results"].setdefault(name, {})[grid] = s = score(pred, masks)
                print(f"{grid:8s} {name:10s} DSC {s['dice']:.3f} failures {s['failure_rate']:.3f} "
                      f"FP {s['false_positive_rate']:.3f}", flush=True)  # fmt: skip
    for name, rows_ in report["results"].items():
        mean = {
            k: float(np.mean([rows_[g][k] for g in GRIDS])) for k in ("dice", "failure_rate", "false_positive_rate")
        }
        rows_["mean"] = mean
        print(f"mean     {name:10s} DSC {mean['dice']:.3f} failures {mean['failure_rate']:.3f} "
              f"FP {mean['false_positive_rate']:.3f}")  # fmt: skip
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

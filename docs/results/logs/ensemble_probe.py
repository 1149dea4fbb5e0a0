"""Would averaging two predictions cut the misses? Teacher + student, and a horizontal-flip pass.

    .venv/bin/python docs/results/logs/ensemble_probe.py WEIGHTS DATA.npz OUT.json

Through the engine (default back-end): the network call of a ``Segmenter`` is replaced by
the variant's mean probability map, the rest of the chain (upsampling, post-processing,
reject rule) is the engine's own. Variants: the primary role alone; the mean of teacher and
student; the mean of the primary role on the frame and on its mirror image (mirrored back).
Each variant costs a second network pass (about 2x the network time).
"""

import json
import sys

import numpy as np
import torch

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice


def score(seg: Segmenter, ds) -> dict:
    vein = ds.masks.reshape(len(ds), -1).any(1)
    res = [seg.segment(f) for f in ds.frames]
    found = np.array([r.mask.any() for r in res])
    d = [dice(r.mask, m) for r, m, v in zip(res, ds.masks, vein, strict=True) if v]
    return {"dice": float(np.mean(d)), "failure_rate": float((vein & ~found).sum() / vein.sum()),
            "false_positive_rate": float((~vein & found).sum() / max((~vein).sum(), 1)),
            "false_accept_rate": float(sum(r.accepted for r, v in zip(res, vein, strict=True) if not v) / max((~vein).sum(), 1))}  # fmt: skip


def main(weights: str, dataset: str, out: str) -> None:
    torch.set_num_threads(1)
    ds = load_dataset(dataset)
    report = {"weights": weights, "dataset": dataset}
    seg = Segmenter(weights)
    report["primary " + seg.role] = score(seg, ds)
    both = Segmenter(weights, uncertainty=True)
    a, b = both._runner, both._partner
    both._partner = None  # the mean replaces the pair; no disagreement term
    both._runner = lambda x: (a(x) + b(x)) / 2
    report["teacher + student mean"] = score(both, ds)
    flip = Segmenter(weights)
    r = flip._runner
    flip._runner = lambda x: (r(x) + np.flip(r(np.ascontiguousarray(np.flip(x, -1))), -1)) / 2
    report["primary + mirrored pass"] = score(flip, ds)
    for k, v in report.items():
        print(k, v if isinstance(v, str) else {m: round(x, 4) for m, x in v.items()}, flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

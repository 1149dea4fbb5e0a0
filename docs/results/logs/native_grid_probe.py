"""Does running the network at the frame's own 70 x 70 grid (padded to 72) keep thin lumens?

    .venv/bin/python docs/results/logs/native_grid_probe.py DATA.npz OUT.json WEIGHTS [ROLE]

The paper resizes every 70 x 70 frame to 64 x 64; a lumen two frame rows tall is then 1.8
network rows. The network is fully convolutional (three stride-2 stages), so it also runs on
a 72 x 72 input: the frame padded by one row and column on each side (edge replication) and
the output cropped back. Eager fp32, one role, the shipped post-processing at 70 x 70 for
both paths, with the binarisation threshold swept (the shipped one is 0.5); then, at 0.5,
a presence threshold swept: the kept mask is dropped unless its peak probability reaches it
(the mask's extent is unchanged). Scored against the frame-size labels. A probe, not the
engine.
"""

import dataclasses
import json
import sys

import cv2
import numpy as np
import torch

from app.segmentation.augment import resize_frame
from app.segmentation.metrics import score_frames, summarize
from app.segmentation.postprocess import DEFAULT_CONFIG, postprocess
from app.segmentation.weights import load_models

THRESHOLDS = (0.5, 0.55, 0.6, 0.65, 0.7)
PRESENCE = (0.5, 0.6, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95)


def _score(masks: np.ndarray, truth: np.ndarray) -> dict:
    s = summarize(score_frames(masks, truth)).to_dict()
    return {
        "dice": s["dice"]["mean"],
        "failure_rate": s["failure_rate"],
        "false_positive_rate": s["false_positive_rate"],
    }


def main(data: str, out: str, weights: str, role: str | None = None) -> None:
    torch.set_num_threads(2)
    d = np.load(data)
    frames, truth = d["frames"], d["masks"]
    models = load_models(weights)
    model = models[role or next(iter(models))].eval()
    n, h, w = frames.shape
    pads = ((72 - h) // 2, 72 - h - (72 - h) // 2, (72 - w) // 2, 72 - w - (72 - w) // 2)
    masks = {(k, t): np.zeros_like(truth) for k in ("resize64", "native72") for t in THRESHOLDS}
    peak = {k: np.zeros(n) for k in ("resize64", "native72")}
    with torch.inference_mode():
        for i in range(n):
            g = frames[i].astype(np.float32)
            x64 = torch.from_numpy(resize_frame(g))
            p64 = torch.softmax(model(x64), 1)[0, 1].numpy()
            prob = {"resize64": cv2.resize(p64, (w, h), interpolation=cv2.INTER_LINEAR)}
            x72 = np.pad(g, ((pads[0], pads[1]), (pads[2], pads[3])), mode="edge") / 255.0
            p72 = torch.softmax(model(torch.from_numpy(x72[None, None].astype(np.float32))), 1)[0, 1].numpy()
            prob["native72"] = p72[pads[0] : pads[0] + h, pads[2] : pads[2] + w]
            for (k, t), m in masks.items():
                config = dataclasses.replace(DEFAULT_CONFIG, threshold=t, mass_floor=min(DEFAULT_CONFIG.mass_floor, t))
                m[i] = postprocess(np.clip(prob[k], 0, 1), config, contact=1.0).mask
                if t == 0.5:
                    peak[k][i] = float(prob[k][m[i] > 0].max()) if m[i].any() else 0.0
    runs = {f"{k} threshold {t}": m for (k, t), m in masks.items()}
    for k in peak:
        runs.update({f"{k} presence {t}": masks[(k, 0.5)] * (peak[k] >= t)[:, None, None] for t in PRESENCE})
    report = {name: _score(m, truth) for name, m in runs.items()}
    for name, r in report.items():
        print(f"{name:27s} DSC {r['dice']:.4f}  failures {r['failure_rate']:.4f}  FP {r['false_positive_rate']:.4f}")
    with open(out, "w") as f:
        json.dump({"data": data, "weights": weights, "role": role, "results": report}, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

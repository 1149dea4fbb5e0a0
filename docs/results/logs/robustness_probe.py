"""How the engine copes with frames unlike this simulator's: gain, gamma, offset, blur
(coarser speckle), noise, size. Vein frames of a labeled dataset, through ``Segmenter``.

    .venv/bin/python docs/results/logs/robustness_probe.py WEIGHTS DATASET OUT.json [BACKEND] [ROLE]

ROLE defaults to ``teacher`` (how the earlier JSONs were made); ``primary`` takes the file's own.
"""

import json
import sys

import cv2
import numpy as np
import torch

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice


def u8(a: np.ndarray) -> np.ndarray:
    return np.clip(a, 0, 255).astype(np.uint8)


def resized(w: int, h: int):
    return (lambda f: cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR),
            lambda m: cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST_EXACT))  # fmt: skip


def variants() -> dict:
    rng = np.random.default_rng(0)
    same = {"as is": lambda f: f}
    same.update({f"gain x{g}": (lambda f, g=g: u8(f * g)) for g in (0.5, 0.7, 1.4, 2.0)})
    same.update({f"gamma {c}": (lambda f, c=c: u8(255 * (f / 255.0) ** c)) for c in (0.6, 1.6)})
    same["offset -40"] = lambda f: u8(f.astype(int) - 40)
    same.update({f"blur sigma {s} px": (lambda f, s=s: cv2.GaussianBlur(f, (0, 0), s)) for s in (0.5, 0.75, 1.0, 1.5)})
    same["noise sigma 12"] = lambda f: u8(f + rng.normal(0, 12, f.shape))
    out = {k: (v, lambda m: m) for k, v in same.items()}
    out.update({"upscaled 128x128": resized(128, 128), "upscaled 256x256": resized(256, 256),
                "resized 100x70": resized(100, 70)})  # fmt: skip
    return out


def main(weights: str, dataset: str, out: str, backend: str = "openvino-int8", role: str = "teacher") -> None:
    torch.set_num_threads(1)
    ds = load_dataset(dataset)
    seg = Segmenter(
        None if weights == "default" else weights, backend=backend, role=None if role == "primary" else role
    )
    vein = np.nonzero(ds.masks.reshape(len(ds.masks), -1).any(1))[0]
    report = {
        "weights": weights,
        "role": seg.role,
        "dataset": dataset,
        "backend": backend,
        "n_vein_frames": int(vein.size),
        "rows": {},
    }
    for name, (frame_fn, mask_fn) in variants().items():
        d, fails = [], 0
        for i in vein:
            r = seg.segment(frame_fn(ds.frames[i]))
            fails += not r.mask.any()
            d.append(dice(r.mask, mask_fn(ds.masks[i])))
        report["rows"][name] = {"dice": float(np.mean(d)), "failure_rate": fails / vein.size}
        print(f"{name:20s} DSC {np.mean(d):.3f}  failures {fails / vein.size:.3f}", flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:6])

"""Score weights files on any ``frames`` + ``masks`` .npz (e.g. ``pymust_frames.npz``), per frame.

    .venv/bin/python docs/results/logs/eval_frames_npz.py FRAMES.npz OUT.json NAME=WEIGHTS [NAME=WEIGHTS ...]

Each frame goes through the engine as ``venibot segment`` runs it (primary role, default
back-end). Per frame: DSC on a vein frame, or whether a vein-free frame got a mask.
"""

import json
import sys

import numpy as np
import torch

from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice


def main(frames_npz: str, out: str, *candidates: str) -> None:
    torch.set_num_threads(1)
    d = np.load(frames_npz)
    frames, masks = d["frames"], d["masks"]
    vein = masks.reshape(len(masks), -1).any(1)
    report = {"frames": frames_npz, "vein_frames": int(vein.sum()), "vein_free_frames": int((~vein).sum())}
    for c in candidates:
        name, weights = c.split("=", 1)
        seg = Segmenter(weights)
        res = [seg.segment(f) for f in frames]
        per = [float(dice(r.mask, m)) if v else bool(r.mask.any()) for r, m, v in zip(res, masks, vein, strict=True)]
        found = sum(bool(r.mask.any()) for r, v in zip(res, vein, strict=True) if v)
        report[name] = {"weights": weights, "role": seg.role, "per_frame": per, "veins_found": found,
                        "dice_mean": float(np.mean([p for p, v in zip(per, vein, strict=True) if v]))}  # fmt: skip
        print(f"{name}: veins found {found}/{int(vein.sum())}, DSC {report[name]['dice_mean']:.3f}, per frame {per}")
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

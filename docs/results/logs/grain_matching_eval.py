"""Held-out checks of speckle-grain matching (rule: grain_matching_rule.md), through the engine.

1. Simulator sets (six test sets, val2): how many frames trigger the rule (none may).
2. External phantoms (three families) and pymust s12 (test): figures with the rule on / off.

    .venv/bin/python docs/results/logs/grain_matching_eval.py OUT.json

``grain_matching_eval.json`` was written at commit 3a95bec (the blur alone);
``grain_level_matching_eval.json`` with the grey-level shift of the rule's addendum.
"""

import json
import sys

import numpy as np
import torch

sys.path.insert(0, "docs/results/logs")
import external_phantom_probe as E  # noqa: E402

from app.imaging.dataset import load_dataset  # noqa: E402
from app.segmentation.augment import resize_frame  # noqa: E402
from app.segmentation.grain import match_grain  # noqa: E402
from app.segmentation.inference import Segmenter  # noqa: E402
from app.segmentation.metrics import dice  # noqa: E402

SIM_SETS = ["sim_val2_s23"] + [f"sim_test_s{s}" for s in (22, 24, 25, 26, 27, 28)]


def figures(seg: Segmenter, frames: np.ndarray, masks: np.ndarray) -> dict:
    vein = masks.reshape(len(masks), -1).any(1)
    res = [seg.segment(f) for f in frames]
    det = np.array([r.mask.any() for r in res])
    return {
        "veins_found": int(det[vein].sum()), "vein_frames": int(vein.sum()),
        "dice": float(np.mean([dice(res[i].mask, masks[i]) for i in np.nonzero(vein)[0]])),
        "false_masks": int(det[~vein].sum()), "vein_free_frames": int((~vein).sum()),
        "accepted_vein_free": int(sum(r.accepted for r, v in zip(res, vein, strict=True) if not v)),
        "smoothed_frames": int(sum(any(n.startswith("speckle finer") for n in r.notes) for r in res)),
    }  # fmt: skip


def main(out: str) -> None:
    torch.set_num_threads(2)
    report = {"simulator_triggers": {}}
    for name in SIM_SETS:
        ds = load_dataset(f"data/{name}.npz")
        hits = sum(match_grain(resize_frame(f)[0, 0])[1].applied for f in ds.frames)
        report["simulator_triggers"][name] = {"frames": len(ds), "smoothed": int(hits)}
        print(name, len(ds), "smoothed", hits, flush=True)
    sets = {}
    for name, (size, fam) in E.FAMILIES.items():
        rng = np.random.default_rng(7)
        pairs = [E.phantom(rng, size, fam) for _ in range(E.FRAMES_PER_FAMILY)]
        sets["external " + name] = (np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]))
    d = np.load("docs/results/logs/pymust_frames_s12.npz")
    sets["pymust s12 (test)"] = (d["frames"], d["masks"])
    d = np.load("docs/results/logs/pymust_frames_val_s13_s14.npz")
    sets["pymust s13+s14 (validation)"] = (d["frames"], d["masks"])
    for on in (False, True):
        seg = Segmenter(grain_matching=on)
        key = "grain_matching_on" if on else "grain_matching_off"
        report[key] = {"backend": seg.backend.value, "role": seg.role}
        for name, (frames, masks) in sets.items():
            row = report[key][name] = figures(seg, frames, masks)
            print(key, name, row, flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

"""False positives and misses of a weights file by the true lumen height of each frame.

The simulator labels a vein only when its lumen is at least ``resolvable_lumen_mm`` high
(0.54 mm); lower, open lumens are drawn but unlabeled, so the labels split a continuum of
heights. This script re-simulates the dataset's lumen heights (same seed, volunteers and
frames as ``venibot dataset simulate``; the frames are checked to be identical), segments
every frame through the engine and counts, per height band, false positives (a mask on a
vein-free frame) and misses (no mask on a vein frame).

    .venv/bin/python docs/results/logs/errors_by_lumen_height.py WEIGHTS DATASET SEED OUT.json [ROLE]
"""

import json
import sys

import numpy as np
import torch

from app.imaging.anatomy import Volunteer
from app.imaging.dataset import load_dataset, session_states
from app.imaging.simulator import ForearmSimulator, ProbeGeometry
from app.segmentation.inference import Segmenter

BANDS_MM = (0.0, 0.3, 0.4, 0.5, 0.54, 0.6, 0.7, 0.8, 1.0, 1.5, 99.0)


def lumen_heights(ds, seed: int) -> np.ndarray:
    probe = ProbeGeometry.load()
    n_vol = int(ds.volunteer.max()) + 1
    frames = len(ds) // n_vol
    heights, images = [], []
    for vi in range(n_vol):
        sim = ForearmSimulator(Volunteer.sample(seed, vi), probe)
        for state, _ in session_states(sim, frames, seed):
            f = sim.render(state)
            heights.append(np.nan if f.vein is None else 2.0 * f.vein.half_height_mm)
            images.append(f.image)
    if not np.array_equal(np.stack(images), ds.frames):
        raise SystemExit("re-simulated frames differ from the dataset: wrong seed or simulator version")
    return np.array(heights)


def main(weights: str, dataset: str, seed: str, out: str, role: str | None = None) -> None:
    torch.set_num_threads(1)
    ds = load_dataset(dataset)
    h = lumen_heights(ds, int(seed))
    seg = Segmenter(weights, role=role)
    det = np.array([seg.segment(f).mask.any() for f in ds.frames])
    vein = ds.masks.reshape(len(ds), -1).any(1)
    rows = []
    for lo, hi in zip(BANDS_MM[:-1], BANDS_MM[1:], strict=True):
        s = (h >= lo) & (h < hi)
        rows.append({"band_mm": [lo, hi], "frames": int(s.sum()), "vein_frames": int((s & vein).sum()),
                     "false_positives": int((s & ~vein & det).sum()), "misses": int((s & vein & ~det).sum())})  # fmt: skip
    s = np.isnan(h)
    rows.append({"band_mm": "collapsed", "frames": int(s.sum()), "vein_frames": int((s & vein).sum()),
                 "false_positives": int((s & ~vein & det).sum()), "misses": int((s & vein & ~det).sum())})  # fmt: skip
    report = {"weights": weights, "role": seg.role, "backend": seg.backend.value, "dataset": dataset,
              "vein_frames": int(vein.sum()), "vein_free_frames": int((~vein).sum()),
              "false_positives": int((~vein & det).sum()), "misses": int((vein & ~det).sum()), "bands": rows}  # fmt: skip
    print(f"{weights} ({seg.role}, {seg.backend.value}) on {dataset}: FP {report['false_positives']}"
          f"/{report['vein_free_frames']}, misses {report['misses']}/{report['vein_frames']}")  # fmt: skip
    for r in rows:
        print(f"  {r['band_mm']}: {r['frames']} frames, {r['vein_frames']} vein, FP {r['false_positives']}, "
              f"misses {r['misses']}")  # fmt: skip
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:6])

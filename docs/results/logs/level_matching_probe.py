"""Validation probe (session 16): grey levels of frames the grain rule already smooths.

After speckle-grain matching, pymust's network inputs are bright and flat (median grey 0.71,
std 0.057) beside the simulator's training frames (sim_train_s20: median 0.464, std 0.135).
For frames the grain rule smoothed, and only those, this maps the grey levels linearly to
the simulator's median and std, with the contrast gain k = 0.135 / std clipped to
[1, KMAX]; pymust validation and the per-pixel-Rayleigh external phantoms (the only family
the grain rule touches), through the engine (default weights).

    .venv/bin/python docs/results/logs/level_matching_probe.py
"""

import functools
import sys

import numpy as np
import torch

from app.segmentation.augment import resize_frame
from app.segmentation.grain import match_grain
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice

sys.path.insert(0, "docs/results/logs")
import external_phantom_probe as E  # noqa: E402

MEDIAN, STD = 0.464, 0.135


def main() -> None:
    torch.set_num_threads(2)
    d = np.load("docs/results/logs/pymust_frames_val_s13_s14.npz")
    sets = {"pymust val": (d["frames"], d["masks"])}
    rng = np.random.default_rng(7)
    pairs = [E.phantom(rng, 70, "fine") for _ in range(E.FRAMES_PER_FAMILY)]
    sets["ext fine 70x70"] = (np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]))
    # The engine as it was when this probe ran: the blur of the grain rule, no grey shift.
    import app.segmentation.inference as inference

    inference.match_grain = functools.partial(match_grain, reference_median=None)
    seg = Segmenter()
    base = seg._runner
    state = {"smoothed": False}
    segment = seg.segment

    def run_levels(kmax):
        def run(batch):
            if not state["smoothed"] or kmax == 0:
                return base(batch)
            g = batch[0, 0]
            k = float(np.clip(STD / max(float(g.std()), 1e-6), 1.0, kmax))
            return base(np.clip((g - np.median(g)) * k + MEDIAN, 0, 1).astype(np.float32)[None, None])

        return run

    for kmax in (0, 1.0, 1.5, 2.0):
        seg._runner = run_levels(kmax)
        line = [f"kmax {kmax}"]
        for name, (frames, masks) in sets.items():
            found = fp = 0
            dd = []
            for f, m in zip(frames, masks, strict=True):
                # The grain rule's decision for this frame (same test the engine makes).
                state["smoothed"] = match_grain(resize_frame(f)[0, 0])[1].applied
                r = segment(f)
                if m.any():
                    found += r.mask.any()
                    dd.append(dice(r.mask, m))
                else:
                    fp += r.mask.any()
            nv = int(masks.reshape(len(masks), -1).any(1).sum())
            line.append(f"{name}: {found}/{nv} FP {fp} DSC {np.mean(dd):.3f}")
        print(" | ".join(line), flush=True)


if __name__ == "__main__":
    main()

"""Frames of this simulator on another probe view, with masks on the same grid (session 40).

    PYTHONPATH=. .venv/bin/python docs/results/logs/wide_field_frames.py OUT.npz WIDTH_MM DEPTH_MM ROWS COLS [SEED]

10 volunteers x 30 frames (the dataset's scan states); the seed defaults to 61. Session 40 made
fov_base (14.4 24 70 70), fov_wide (28.8 40 128 96), fov_wide62 (the same, seed 62) and
fov_deep (14.4 40 117 70).
"""

import sys
import time

import numpy as np

from app.imaging.dataset import session_states
from app.imaging.simulator import ForearmSimulator, ProbeGeometry, Volunteer


def main(out: str, width_mm: str, depth_mm: str, rows: str, cols: str, seed: str = "61") -> None:
    w, d, s = float(width_mm), float(depth_mm), int(seed)
    view = ProbeGeometry(rows=int(rows), cols=int(cols), width_mm=w, depth_mm=d, elements=round(w / 0.3))
    t = time.time()
    frames, masks = [], []
    for vi in range(10):
        vol = Volunteer.sample(s, vi)
        ref, sim = ForearmSimulator(vol, ProbeGeometry()), ForearmSimulator(vol, view)
        for state, _ in session_states(ref, 30, s):
            f = sim.render(state)
            frames.append(f.image)
            masks.append(f.mask)
    m = np.stack(masks).astype(np.uint8)
    np.savez(out, frames=np.stack(frames), masks=m)
    veins = int((m.reshape(len(m), -1).max(1) > 0).sum())
    print(f"{out}: {m.shape}, {time.time() - t:.1f} s, vein frames {veins}")


if __name__ == "__main__":
    main(*sys.argv[1:])

"""Speckle grain of each data set: lag-1 autocorrelation of the network input, per axis.

Each frame is resized as the engine does (64 x 64), its slow trend (Gaussian, 4 px) removed,
and the lag-1 autocorrelation taken laterally (rho_x) and axially (rho_y); percentiles
0/1/5/50/95 per set. Session 16 (grain_matching_rule.md).

    .venv/bin/python docs/results/logs/speckle_grain_stats.py
"""

import cv2
import numpy as np

from app.imaging.dataset import load_dataset
from app.segmentation.augment import resize_frame

SETS = ("sim_train_s20", "sim_val2_s23", "sim_test_s22", "sim_test_s27", "phantom_train_s30",
        "phantom_train_s32_fill", "multigrid_train_s40_v2")  # fmt: skip


def lag1(frame: np.ndarray) -> tuple[float, float]:
    g = resize_frame(frame)[0, 0].astype(np.float64)
    g = g - cv2.GaussianBlur(g, (0, 0), 4)
    v = (g * g).mean()
    return (g[:, 1:] * g[:, :-1]).mean() / v, (g[1:] * g[:-1]).mean() / v


def show(name: str, frames: np.ndarray) -> None:
    a = np.array([lag1(f) for f in frames])
    q = np.percentile(a, [0, 1, 5, 50, 95], axis=0)
    print(f"{name:<26} n={len(a):5d} rho_x p0/1/5/50/95 {np.round(q[:, 0], 2)}  rho_y {np.round(q[:, 1], 2)}")


def main() -> None:
    for name in SETS:
        frames = load_dataset(f"data/{name}.npz").frames
        show(name, frames[:: max(1, len(frames) // 1500)])
    ext = np.load("docs/results/logs/external_phantom_frames.npz")
    for key in ext.files:
        show("ext " + key, ext[key])
    for name in ("pymust_frames_s12", "pymust_frames_val_s13_s14"):
        show(name, np.load(f"docs/results/logs/{name}.npz")["frames"])


if __name__ == "__main__":
    main()

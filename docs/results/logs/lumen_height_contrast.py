"""How dark is a lumen of a given true height? Model-free, straight from the simulator.

    .venv/bin/python docs/results/logs/lumen_height_contrast.py OUT.json

60 volunteers of population seed 99 (used nowhere else), 30 frames each through
``session_states`` as ``venibot dataset simulate`` scans them. For every frame with an open
vein: its true full height ``2 * half_height_mm`` and the same-depth contrast of its
*geometric* lumen (the ellipse, whatever the label rule says): mean grey of two boxes beside
it (same rows, each as wide as the lumen, 2 px away) minus the lumen's mean grey. Positive =
the lumen is darker than the tissue beside it. Binned by height around the label threshold
(``ProbeGeometry.resolvable_lumen_mm``, 0.54 mm) and around two rows plus the FWHM (0.89 mm).
"""

import json
import sys

import numpy as np

from app.imaging.anatomy import Volunteer
from app.imaging.dataset import session_states
from app.imaging.simulator import ForearmSimulator, ProbeGeometry

GAP_PX = 2
EDGES_MM = [0.0, 0.3, 0.42, 0.54, 0.66, 0.77, 0.88, 1.0, 1.2, 1.5, 2.0, 5.0]


def same_depth_contrast(image: np.ndarray, lumen: np.ndarray) -> float:
    rows = np.where(lumen.any(1))[0]
    cols = np.where(lumen.any(0))[0]
    w = cols[-1] - cols[0] + 1
    r0, r1 = rows[0], rows[-1] + 1
    f = image.astype(np.float64)
    left = f[r0:r1, max(0, cols[0] - GAP_PX - w) : max(0, cols[0] - GAP_PX)]
    right = f[r0:r1, cols[-1] + 1 + GAP_PX : cols[-1] + 1 + GAP_PX + w]
    side = np.concatenate([left.ravel(), right.ravel()])
    return float(side.mean() - f[lumen].mean()) if side.size >= 4 else float("nan")


def main(out: str) -> None:
    probe = ProbeGeometry.load()
    heights, contrast = [], []
    for vi in range(60):
        sim = ForearmSimulator(Volunteer.sample(99, vi), probe)
        for state, _ in session_states(sim, 30, 99):
            frame = sim.render(state)
            if frame.vein is None:
                continue
            lumen = sim._ellipse_mask(frame.vein)
            if lumen.any():
                heights.append(2.0 * frame.vein.half_height_mm)
                contrast.append(same_depth_contrast(frame.image, lumen))
    h, c = np.array(heights), np.array(contrast)
    bins = []
    for lo, hi in zip(EDGES_MM[:-1], EDGES_MM[1:], strict=True):
        s = (h >= lo) & (h < hi) & np.isfinite(c)
        if s.any():
            bins.append({"height_mm": [lo, hi], "n": int(s.sum()), "mean_contrast_grey": round(float(c[s].mean()), 2),
                         "sem_grey": round(float(c[s].std() / np.sqrt(s.sum())), 2),
                         "darker_fraction": round(float((c[s] > 0).mean()), 3)})  # fmt: skip
    report = {
        "resolvable_lumen_mm": probe.resolvable_lumen_mm,
        "row_pitch_mm": probe.dz_mm,
        "axial_fwhm_mm": 2.355 * probe.axial_sigma_mm,
        "frames_with_open_vein": int(h.size),
        "bins": bins,
    }
    print(json.dumps(report, indent=1))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

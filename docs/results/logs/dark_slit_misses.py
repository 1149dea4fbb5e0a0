"""Which of the default weights' misses on the six test sets are dark slits, plain to the eye?

For every vein frame the default misses (engine, primary role): the lumen's darkest grey,
its mean grey against tissue at the same depth beside it (two boxes as wide as the mask,
2 px away), its label height in rows, and whether the simulator-only file finds it.
Writes docs/results/logs/dark_slit_misses.json.
"""

import json
import sys
from pathlib import Path

import numpy as np

from app.segmentation.inference import Segmenter

SETS = [f"data/sim_test_s{s}.npz" for s in (22, 24, 25, 26, 27, 28)]


def beside_contrast(frame: np.ndarray, mask: np.ndarray) -> float:
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    w = c1 - c0
    boxes = [frame[r0:r1, max(c0 - 2 - w, 0) : max(c0 - 2, 0)], frame[r0:r1, c1 + 2 : c1 + 2 + w]]
    vals = np.concatenate([b.ravel() for b in boxes if b.size])
    return float(vals.mean() - frame[mask > 0].mean()) if vals.size else float("nan")


def main() -> None:
    default, simulator = Segmenter("default"), Segmenter("simulator")
    misses = []
    n_vein = 0
    for path in SETS:
        d = np.load(path)
        for i in np.flatnonzero(d["masks"].reshape(len(d["masks"]), -1).any(1)):
            n_vein += 1
            f, m = d["frames"][i], d["masks"][i]
            if default.segment(f).centroid_px is not None:
                continue
            misses.append(
                dict(
                    set=path, index=int(i), volunteer=int(d["volunteer"][i]), condition=int(d["condition"][i]),
                    rows=int(np.any(m, 1).sum()), min_grey=int(f[m > 0].min()),
                    contrast_beside=beside_contrast(f, m),
                    simulator_finds=simulator.segment(f).centroid_px is not None,
                )
            )  # fmt: skip
    dark = [x for x in misses if x["min_grey"] <= 20 and x["contrast_beside"] >= 20]
    summary = dict(
        vein_frames=n_vein, misses=len(misses),
        dark_slits=len(dark), dark_slits_found_by_simulator_file=sum(x["simulator_finds"] for x in dark),
        other_misses_found_by_simulator_file=sum(x["simulator_finds"] for x in misses if x not in dark),
        rule="dark slit: darkest lumen pixel <= 20 and lumen >= 20 grey levels darker than the tissue beside it",
    )  # fmt: skip
    Path("docs/results/logs/dark_slit_misses.json").write_text(
        json.dumps(dict(summary=summary, misses=misses), indent=1)
    )
    json.dump(summary, sys.stdout, indent=1)


if __name__ == "__main__":
    main()

"""Relabel the multi-grid training set with the 0.8 mm rule (session 14; relabel_l08.sh).

    .venv/bin/python docs/results/logs/relabel_multigrid_l08.py IN.npz OUT.npz SEED

The labels of ``multigrid_dataset.py`` are the 70 x 70 render's masks of each scan state, so
only those are re-rendered; the frames are copied. As a check, the old rule
(``min_lumen_mm=0``) must give back the input's masks exactly.
"""

import sys

import numpy as np

from app.imaging.dataset import mask_centroids, session_states
from app.imaging.simulator import ForearmSimulator, ProbeGeometry, Volunteer


def main(src: str, out: str, seed: str) -> None:
    seed_i = int(seed)
    d = dict(np.load(src))
    n_vol = int(d["volunteer"].max()) + 1
    old, new = [], []
    for vi in range(n_vol):
        vol = Volunteer.sample(seed_i, vi)
        ref_old = ForearmSimulator(vol, ProbeGeometry(), min_lumen_mm=0.0)
        ref = ForearmSimulator(vol, ProbeGeometry(), min_lumen_mm=0.8)
        for state, _ in session_states(ref, 30, seed_i):
            old.append(ref_old.render(state).mask)
            new.append(ref.render(state).mask)
    old_a, new_a = np.stack(old), np.stack(new)
    if not np.array_equal(old_a, d["masks"]):
        raise SystemExit("the old rule does not give back the input's masks: wrong seed or simulator version")
    d["masks"] = new_a
    d["centroid_px"] = mask_centroids(new_a)
    np.savez(out, **d)
    va, vb = old_a.reshape(len(old_a), -1).any(1), new_a.reshape(len(new_a), -1).any(1)
    print(f"{out}: masks of the old rule identical to {src}; vein frames {va.sum()} -> {vb.sum()} of {len(va)}")


if __name__ == "__main__":
    main(*sys.argv[1:4])

"""A training set of this simulator's frames rendered on other pixel grids (session 12).

    .venv/bin/python docs/results/logs/multigrid_dataset.py OUT.npz SEED VOLUNTEERS

Each volunteer gets one grid (rows uniform in 48-256, columns rows x U(0.5, 1.5) within
40-256); every frame is rendered on it and brought to 70 x 70 by the frame sources' own
conversion (``ImageNormalizer``: ``INTER_AREA`` to shrink, ``INTER_LINEAR`` where a side is
enlarged). The label is the 70 x 70 render's mask of the same scan state (the label rule of
the other training data), all frames labeled.

``data/multigrid_train_s40.npz`` (round 11) was made before the sources interpolated small
sides: there every frame went through ``INTER_AREA`` (commit 341c40d has that version);
``data/multigrid_train_s40_v2.npz`` (round 12) with this one.
"""

import sys

import numpy as np

from app.imaging.dataset import mask_centroids, session_states
from app.imaging.simulator import ForearmSimulator, ProbeGeometry, Volunteer
from app.imaging.sources import ImageNormalizer


def main(out: str, seed: str, volunteers: str) -> None:
    seed_i, n_vol = int(seed), int(volunteers)
    rng = np.random.default_rng([seed_i, 0x6D67])
    frames, masks, vol_ids, conds, grids = [], [], [], [], []
    to_frame = ImageNormalizer("multigrid")
    for vi in range(n_vol):
        rows = int(rng.integers(48, 257))
        cols = int(np.clip(round(rows * rng.uniform(0.5, 1.5)), 40, 256))
        vol = Volunteer.sample(seed_i, vi)
        ref = ForearmSimulator(vol, ProbeGeometry())
        sim = ForearmSimulator(vol, ProbeGeometry(rows=rows, cols=cols))
        for state, cond in session_states(ref, 30, seed_i):
            image = sim.render(state).image
            frames.append(to_frame(image)[0])
            masks.append(ref.render(state).mask)
            vol_ids.append(vi)
            conds.append(int(cond))
        grids.append((rows, cols))
        print(f"volunteer {vi}: {rows} x {cols}", flush=True)
    masks_a = np.stack(masks).astype(np.uint8)
    np.savez(
        out,
        frames=np.stack(frames).astype(np.uint8),
        masks=masks_a,
        volunteer=np.array(vol_ids, np.int32),
        labeled=np.ones(len(frames), bool),
        centroid_px=mask_centroids(masks_a),
        condition=np.array(conds, np.uint8),
        grid=np.array(grids, np.int32),
    )


if __name__ == "__main__":
    main(*sys.argv[1:])

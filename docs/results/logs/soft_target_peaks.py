"""How many labeled vein frames get a 64 x 64 soft target whose peak is under the 0.5 threshold.

Session 22. The round-4 record left open whether the soft targets themselves teach the network
to miss one-row lumens (a target under 0.5 everywhere). This counts it on a training set.

    .venv/bin/python docs/results/logs/soft_target_peaks.py data/sim_train_s20.npz
"""

import sys

import numpy as np
import torch

from app.segmentation.augment import resize_masks


def main(path: str) -> None:
    masks = np.load(path)["masks"]
    vein = masks[masks.reshape(len(masks), -1).any(1)]
    peaks = np.concatenate([resize_masks(torch.as_tensor(vein[i : i + 2000])).amax((1, 2, 3)).numpy()
                            for i in range(0, len(vein), 2000)])  # fmt: skip
    print(f"{path}: {len(peaks)} vein frames; soft-target peak < 0.5: {(peaks < 0.5).sum()} "
          f"({(peaks < 0.5).mean():.2%}), < 0.7: {(peaks < 0.7).sum()}; percentiles 1/5/10: "
          f"{np.percentile(peaks, [1, 5, 10]).round(3).tolist()}")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1])

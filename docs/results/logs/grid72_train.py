"""``venibot train`` with the network fed 72 x 72 instead of 64 x 64 (session 24, a probe).

    .venv/bin/python docs/results/logs/grid72_train.py TRAIN-ARGS...

The paper resizes every 70 x 70 frame to 64 x 64, so a lumen two frame rows tall is 1.8
network rows; the native-grid probe (``native_grid_probe.py``) found round 18 misses fewer
thin veins when run untrained on the frame's own grid, at many more false positives. This
runs the trainer unchanged except that frames and targets are resized to 72 x 72 (70 x 70
scaled by 1.03; the network is fully convolutional, so its layers and weights are the
same). The trainer's own validation runs at 72 too. The file it writes is a probe: the
inference engine runs every file at 64 x 64, so it is scored by ``grid72_eval.py``, never
shipped.
"""

import functools
import sys
import types

from app.cli import main as cli_main
from app.segmentation import augment, training

GRID_PX = 72


def bound_augment(**resize_kwargs) -> types.ModuleType:
    """``app.segmentation.augment`` with ``resize_frames`` / ``resize_masks`` bound to ``resize_kwargs``."""
    shim = types.ModuleType("augment_bound")
    shim.__dict__.update(vars(augment))
    shim.resize_frames = functools.partial(augment.resize_frames, **resize_kwargs)
    shim.resize_masks = functools.partial(augment.resize_masks, **resize_kwargs)
    return shim


if __name__ == "__main__":
    training.aug = bound_augment(size_px=GRID_PX)
    sys.exit(cli_main(["train", *sys.argv[1:]]))

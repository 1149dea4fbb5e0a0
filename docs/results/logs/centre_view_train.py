"""``venibot train`` with the network fed the frame's centre at its own scale (session 24).

    .venv/bin/python docs/results/logs/centre_view_train.py TRAIN-ARGS...

The trainer unchanged except that frames and targets reach the network through field of
view ``"centre"`` (:func:`app.segmentation.augment.view_window`: the centre 64 x 64 of a
70 x 70 frame, pixel for pixel) instead of the paper's resize of the whole frame; its own
validation runs the same way, its probabilities placed back in the frame's window. The exported file records ``field_of_view: centre``
(``mark_view.py``) so the engine feeds it the same way.
"""

import sys
import types

from grid72_train import bound_augment

from app.cli import main as cli_main
from app.segmentation import augment, training


def view_module(view: str) -> types.ModuleType:
    """``app.segmentation.augment`` with its resizing functions bound to field of view ``view``."""
    shim = bound_augment(view=view)

    def upsample_probabilities(prob, shape_px):
        # The view's probabilities onto the whole frame: resized to the window, 0 outside it.
        rows, cols = augment.view_window(shape_px, view)
        inner = augment.upsample_probabilities(prob, (rows.stop - rows.start, cols.stop - cols.start))
        out = inner.new_zeros((inner.shape[0], *shape_px))
        out[:, rows, cols] = inner
        return out

    shim.upsample_probabilities = upsample_probabilities
    return shim


if __name__ == "__main__":
    training.aug = view_module("centre")
    sys.exit(cli_main(["train", *sys.argv[1:]]))

"""What of a frame the network sees, and the resampling onto its 64 x 64 grid (no torch).

The live path (:meth:`app.segmentation.inference.Segmenter.segment`) uses only this module
to prepare a frame, so a segmenter whose engine is already built never imports torch
(:mod:`app.segmentation.engines`). :func:`app.segmentation.augment.resize_frames`, the
training transform, is the same map in torch; a test holds the two equal.
"""

from __future__ import annotations

import functools

import numpy as np

from app.errors import SegmentationError
from app.segmentation.architecture import INPUT_SIZE_PX

#: What of a frame the network sees. ``"full"``: the whole frame resized to 64 x 64 (the
#: paper). ``"centre"``: the frame's centre ``64/70`` of each side, so a scanner frame of
#: 70 x 70 reaches the network at its own scale, pixel for pixel, and a two-row lumen stays
#: two rows (the outer 3 px of each side are not seen).
FIELDS_OF_VIEW = ("full", "centre")
#: Side of the scanner's frames (the probe's 70 x 70 grid), the scale ``"centre"`` keeps.
SCANNER_SIDE_PX = 70


def view_window(shape_hw: tuple[int, int], view: str = "full", size_px: int = INPUT_SIZE_PX) -> tuple[slice, slice]:
    """The rows and columns of a ``shape_hw`` frame that field of view ``view`` feeds the network.

    Raises
    ------
    SegmentationError
        If ``view`` is not one of :data:`FIELDS_OF_VIEW`.
    """
    h, w = int(shape_hw[0]), int(shape_hw[1])
    if view == "full":
        return slice(0, h), slice(0, w)
    if view != "centre":
        raise SegmentationError(f"field of view must be one of {FIELDS_OF_VIEW}, got {view!r}")
    wh = min(h, max(1, round(h * size_px / SCANNER_SIDE_PX)))
    ww = min(w, max(1, round(w * size_px / SCANNER_SIDE_PX)))
    top, left = (h - wh) // 2, (w - ww) // 2
    return slice(top, top + wh), slice(left, left + ww)


@functools.lru_cache(maxsize=32)
def resize_matrix(n_in: int, n_out: int) -> np.ndarray:
    """The ``(n_out, n_in)`` matrix of anti-aliased bilinear resampling along one axis.

    Half-pixel centres (``align_corners=False``); downsampling widens the triangle filter
    to the scale ``n_in / n_out``; each row's weights sum to 1 over the input pixels they
    reach. This is the map of ``torch.nn.functional.interpolate(mode="bilinear",
    antialias=True)``, so ``R_h @ frame @ R_w.T`` equals the training transform.
    """
    if n_in < 1 or n_out < 1:
        raise SegmentationError(f"cannot resample {n_in} px to {n_out} px")
    scale = n_in / n_out
    support = max(scale, 1.0)  # half-width of the filter in input pixels
    inv = 1.0 / support
    out = np.zeros((n_out, n_in), np.float64)
    for i in range(n_out):
        centre = scale * (i + 0.5)
        lo = max(int(centre - support + 0.5), 0)
        hi = min(int(centre + support + 0.5), n_in)
        j = np.arange(lo, hi, dtype=np.float64)
        w = np.maximum(0.0, 1.0 - np.abs((j - centre + 0.5) * inv))
        total = w.sum()
        out[i, lo:hi] = w / total if total > 0 else w
    return np.ascontiguousarray(out, np.float32)


def resize_frame(grey: np.ndarray, size_px: int = INPUT_SIZE_PX, view: str = "full") -> np.ndarray:
    """One finite grey frame ``(H, W)`` (0-255) to a ``(1, 1, size, size)`` float32 batch in [0, 1].

    The field of view ``view`` of the frame, resampled by two small matrix products
    (anti-aliased bilinear is separable and linear): the map of
    :func:`app.segmentation.augment.resize_frames`, without torch.
    """
    g = np.asarray(grey, np.float32)
    if g.ndim != 2:
        raise SegmentationError(f"frame must be an (H, W) grey image, got shape {g.shape}")
    rows, cols = view_window(g.shape, view, size_px)
    g = g[rows, cols]
    h, w = g.shape
    if (h, w) != (size_px, size_px):
        g = resize_matrix(h, size_px) @ g @ resize_matrix(w, size_px).T
    return np.clip(g * np.float32(1.0 / 255.0), 0.0, 1.0, dtype=np.float32)[None, None]

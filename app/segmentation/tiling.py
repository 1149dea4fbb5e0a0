"""Frames of a wider or deeper field than the network's, segmented at the scale it was trained on.

The network learned veins at the probe's scale: a 70 x 70 frame covering 24 mm of depth and
14.4 mm of width (:data:`TRAINED_FIELD_MM`). A frame that covers more (another scanner's or
simulator's 40 mm deep, 30 mm wide view) shrunk whole to 64 x 64 shows the vein two or three
times smaller than any the network has seen, and it is mostly missed. When a frame's pixel
spacing is known (``Frame.meta["pixel_spacing_mm"]``: DICOM, NIfTI, MetaImage / NRRD,
OpenIGTLink, or ``?pixel_spacing_mm=`` on a file source), :func:`plan_tiles` resamples it to
the trained spacing and covers it with overlapping windows of the trained field; each window
goes through the network as a frame of its own (a side shorter than one window, a shallower or
narrower field, is padded with its edge pixels and cropped back after), and :func:`merge` makes one map of the frame
from them: each pixel takes its probability from the window whose centre is nearest, where the
network saw it with the most context. The post-processing then runs once, on that map. A frame
within a quarter of the trained field on both axes keeps the one-window path.

Measured on this simulator's frames of a 40 x 28.8 mm view (128 x 96 px, 3 x 3 windows; session
40, held-out seed 62, the merge chosen on seed 61 by a rule fixed before): DSC 0.855 with 3 of
227 veins missed and 11 of 73 vein-free frames masked, against 0.742 / 8 / 6 for blending the
windows by a tent weight, and DSC 0.29 / 65 % missed seen whole (seed 61). A 14 mm deep field
(41 x 70 px), padded below rather than stretched: DSC 0.899 with 5 of 226 missed, against 0.724
with 21 (held-out seed 62; docs/results/logs/tiling_merge_choice_s40.log).

No torch here: the plan is plain arithmetic, :func:`merge` numpy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from app.errors import SegmentationError, SourceError
from app.imaging.sources import check_pixel_spacing

#: The field the shipped weights were trained on, (depth, width) in mm: the simulated probe's
#: 24 mm deep, 48 x 0.3 mm wide view (:class:`app.imaging.simulator.ProbeGeometry`).
TRAINED_FIELD_MM = (24.0, 14.4)
#: The trained frame's grid (rows, cols), so its spacing is ``TRAINED_FIELD_MM / TRAINED_GRID_PX``.
TRAINED_GRID_PX = (70, 70)
#: A frame whose field is within this factor of the trained one on both axes is not tiled.
TILE_ABOVE = 1.25
#: Windows overlap by at least half their side.
MAX_STRIDE_FRACTION = 0.5
#: At most this many windows a frame (a 60 x 60 mm frame needs 30): beyond, the spacing is refused.
MAX_TILES = 64


@dataclass(frozen=True, slots=True)
class TilePlan:
    """How a frame is covered: the frame at the trained spacing, placed on a canvas at least one
    window large (padded below and on both sides where it is smaller), and the windows on it."""

    shape_hw: tuple[int, int]  # the frame, as given
    resampled_hw: tuple[int, int]  # the frame at the trained spacing
    canvas_hw: tuple[int, int]  # at least one window on each axis
    left_px: int  # where the frame's first column lies on the canvas (its first row is row 0)
    window_hw: tuple[int, int]  # one window (the trained grid)
    origins: tuple[tuple[int, int], ...]  # (row, col) of each window on the canvas
    field_mm: tuple[float, float]  # the frame's (depth, width)

    @property
    def tiles(self) -> int:
        return len(self.origins)

    @property
    def padded(self) -> bool:
        return self.canvas_hw != self.resampled_hw

    def crop(self, canvas: np.ndarray) -> np.ndarray:
        """The frame's part of a map of the canvas."""
        (h, w), c = self.resampled_hw, self.left_px
        return canvas[:h, c : c + w]

    def describe(self) -> str:
        rows = len({r for r, _ in self.origins})
        cols = len({c for _, c in self.origins})
        how = f"{rows} x {cols} overlapping windows" if self.tiles > 1 else "one window"
        return (
            f"field {self.field_mm[0]:.1f} x {self.field_mm[1]:.1f} mm (depth x width) against the trained "
            f"{TRAINED_FIELD_MM[0]:g} x {TRAINED_FIELD_MM[1]:g} mm: segmented at the trained scale in {how}"
            + (" (the smaller side padded with its edge pixels)" if self.padded else "")
        )


def check_spacing(spacing_mm: object) -> tuple[float, float]:
    """A pixel spacing as (row, column) mm (the sources' rule: one number is square pixels)."""
    try:
        spacing = check_pixel_spacing("pixel spacing", spacing_mm)
    except SourceError as exc:
        raise SegmentationError(str(exc)) from None
    if spacing is None:
        raise SegmentationError("pixel spacing: none given")
    return spacing


def _starts(length: int, window: int) -> tuple[int, ...]:
    """Window starts covering ``length`` px, evenly spread, each step at most half a window."""
    if length <= window:
        return (0,)
    steps = math.ceil((length - window) / (window * MAX_STRIDE_FRACTION))
    return tuple(round(k * (length - window) / steps) for k in range(steps + 1))


def plan_tiles(shape_hw: tuple[int, int], spacing_mm: object) -> TilePlan | None:
    """The windows for a frame of ``shape_hw`` pixels of ``spacing_mm``, or ``None`` for one window.

    ``None`` when the frame's field is within :data:`TILE_ABOVE` of the trained field on both
    axes (the usual path fits it). A side shorter than one trained window is padded to one
    window with its edge pixels, depth below the frame and width on both sides, and the
    windows' maps are cropped back (:meth:`TilePlan.crop`).

    Raises
    ------
    SegmentationError
        If the spacing is not one or two positive numbers, or would need more than
        :data:`MAX_TILES` windows.
    """
    return _plan((int(shape_hw[0]), int(shape_hw[1])), check_spacing(spacing_mm))


@functools.lru_cache(maxsize=64)
def _plan(shape_hw: tuple[int, int], spacing_mm: tuple[float, float]) -> TilePlan | None:
    """:func:`plan_tiles` once per frame size and spacing: a stream asks the same for every frame."""
    (h, w), (row_mm, col_mm) = shape_hw, spacing_mm
    field = (h * row_mm, w * col_mm)
    ratio = (field[0] / TRAINED_FIELD_MM[0], field[1] / TRAINED_FIELD_MM[1])
    if max(ratio) <= TILE_ABOVE and min(ratio) >= 1.0 / TILE_ABOVE:
        return None
    wh, ww = TRAINED_GRID_PX
    rh, rw = max(1, round(ratio[0] * wh)), max(1, round(ratio[1] * ww))
    ch, cw = max(wh, rh), max(ww, rw)
    origins = tuple((r, c) for r in _starts(ch, wh) for c in _starts(cw, ww))
    if len(origins) > MAX_TILES:
        raise SegmentationError(
            f"a {field[0]:.0f} x {field[1]:.0f} mm frame (pixel spacing {row_mm:g} x {col_mm:g} mm) would need "
            f"{len(origins)} windows of the trained {TRAINED_FIELD_MM[0]:g} x {TRAINED_FIELD_MM[1]:g} mm; "
            f"at most {MAX_TILES}: check the spacing"
        )
    return TilePlan((h, w), (rh, rw), (ch, cw), (cw - rw) // 2, (wh, ww), origins, field)


@functools.lru_cache(maxsize=64)
def owners(plan: TilePlan) -> np.ndarray:
    """For each pixel of the resampled grid, the index of the window whose centre is nearest
    (Chebyshev distance; ties to the earlier window). Every window covers the pixels it owns."""
    (h, w), (wh, ww) = plan.canvas_hw, plan.window_hw
    rows, cols = np.arange(h, dtype=np.float32)[:, None], np.arange(w, dtype=np.float32)[None, :]
    best = np.full((h, w), np.inf, np.float32)
    owner = np.zeros((h, w), np.int32)
    for k, (r, c) in enumerate(plan.origins):
        dist = np.maximum(np.abs(rows - (r + (wh - 1) / 2)), np.abs(cols - (c + (ww - 1) / 2)))
        nearer = dist < best
        owner[nearer], best[nearer] = k, dist[nearer]
    owner.flags.writeable = False  # cached: shared by every frame of the plan
    return owner


def merge(plan: TilePlan, maps: list[np.ndarray]) -> np.ndarray:
    """One map of the canvas from the windows' maps: each pixel from its :func:`owners` window."""
    if len(maps) != plan.tiles:
        raise SegmentationError(f"{len(maps)} window maps for a plan of {plan.tiles}")
    wh, ww = plan.window_hw
    owner = owners(plan)
    out = np.zeros(plan.canvas_hw, np.float32)
    for k, ((r, c), m) in enumerate(zip(plan.origins, maps, strict=True)):
        if m.shape != (wh, ww):
            raise SegmentationError(f"a window map of shape {m.shape}; expected {(wh, ww)}")
        mine = owner[r : r + wh, c : c + ww] == k
        out[r : r + wh, c : c + ww][mine] = m[mine]
    return out

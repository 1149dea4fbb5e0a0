"""Grey levels of any pixel type on the 0–255 scale, stable over a stream.

Scanners and simulators deliver uint8, 10–16-bit integers in uint16, or floats (an envelope
in [0, 1], grey levels in [0, 255], decibels in [−60, 0], ...). Everything downstream (the
network, the reject rule's dark-column test, the views) works on 0–255. The mapping is chosen
from the first frame (or a whole file, :meth:`IntensityMap.calibrate`) and kept, widened only
when a later frame exceeds it, so a stream's brightness does not flicker from frame to frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class IntensityNote:
    """What a mapping did, once per kind: ``key`` names the kind, ``message`` says it."""

    key: str
    message: str


class IntensityMap:
    """Maps integer and float images to float32 on the 0–255 scale (uint8 passes unchanged).

    - uint8: unchanged; int8: shifted into 0..255; bool: 0 / 255.
    - wider integers: scaled by the smallest usual bit depth holding the data (a 12-bit
      scanner stored in uint16 has full scale 4095, not 65535); negative values clip to 0.
    - floats: [0, 1] → 0–255 and [0, 255] unchanged when the data lie inside them, any
      other range mapped linearly from its (finite) minimum and maximum.

    Non-finite pixels are left as they are (the caller decides what a NaN frame means) and
    do not enter the range.
    """

    def __init__(self) -> None:
        self.int_full_scale: float | None = None
        self.float_range: tuple[float, float] | None = None

    def calibrate(self, array: np.ndarray) -> None:
        """Fix the mapping from a whole stack of frames (any leading shape)."""
        a = np.asarray(array)
        if a.size == 0:
            return
        if np.issubdtype(a.dtype, np.floating):
            finite = a[np.isfinite(a)]
            if finite.size:
                self.float_range = _float_range(float(finite.min()), float(finite.max()))
        elif np.issubdtype(a.dtype, np.integer) and a.dtype.itemsize > 1:
            self.int_full_scale = _full_scale(int(a.max()))

    def __call__(self, a: np.ndarray) -> tuple[np.ndarray, list[IntensityNote]]:
        """Map one image (any shape); returns it on 0–255 and the notes on what was done.

        Raises
        ------
        TypeError
            If the pixels are not integer, float or bool.
        """
        a = np.asarray(a)
        if a.dtype == np.uint8:
            return a, []
        if a.dtype == np.bool_:
            return a.astype(np.uint8) * np.uint8(255), []
        if np.issubdtype(a.dtype, np.integer):
            if a.dtype.itemsize == 1:  # int8
                return (a.astype(np.int16) + 128).astype(np.uint8), []
            notes = []
            lo = int(a.min()) if a.size else 0
            hi = int(a.max()) if a.size else 0
            if lo < 0:
                notes.append(IntensityNote("negative", f"negative pixel values (min {lo}) clipped to 0"))
            if self.int_full_scale is None or hi > self.int_full_scale:
                self.int_full_scale = _full_scale(hi)
            notes.append(
                IntensityNote(
                    f"int{self.int_full_scale:g}",
                    f"{a.dtype} pixels scaled to 8 bits with full scale {self.int_full_scale:g}",
                )
            )
            return np.clip(a.astype(np.float32) * (255.0 / self.int_full_scale), 0.0, 255.0), notes
        if np.issubdtype(a.dtype, np.floating):
            finite = a[np.isfinite(a)] if a.size else a
            if finite.size:
                lo, hi = float(finite.min()), float(finite.max())
                if self.float_range is None:
                    self.float_range = _float_range(lo, hi)
                elif lo < self.float_range[0] or hi > self.float_range[1]:
                    self.float_range = _float_range(min(lo, self.float_range[0]), max(hi, self.float_range[1]))
            r_lo, r_hi = self.float_range or (0.0, 255.0)
            if (r_lo, r_hi) == (0.0, 255.0):
                return a.astype(np.float32, copy=False), []
            note = IntensityNote(f"float{(r_lo, r_hi)}", f"float pixels mapped from [{r_lo:g}, {r_hi:g}] to 0–255")
            with np.errstate(invalid="ignore"):
                mapped = np.clip((a.astype(np.float32) - r_lo) * (255.0 / (r_hi - r_lo)), 0.0, 255.0)
            return mapped, [note]
        raise TypeError(f"unsupported pixel type {a.dtype}; expected an integer, float or bool image")


def _full_scale(max_value: int) -> float:
    for bits in (8, 10, 12, 14, 16, 24, 32, 64):
        if max_value < 2**bits:
            return float(2**bits - 1)
    return float(max_value)


def _float_range(lo: float, hi: float) -> tuple[float, float]:
    if lo >= 0.0 and hi <= 1.0:
        return 0.0, 1.0
    if lo >= 0.0 and hi <= 255.0:
        return 0.0, 255.0
    return lo, hi if hi > lo else lo + 1.0

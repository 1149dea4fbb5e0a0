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

#: Skewness of a frame's positive pixels above which it looks like a linear envelope. Measured
#: on 300 frames of a simulated test set (session 40): log-compressed, 99 % under 1.75 and
#: none over 2.41; the same frames as linear envelopes, 99 % over 2.48 at 55 dB of dynamic
#: range and over 1.71 at 40 dB (so a 40 dB envelope is often not noticed).
LINEAR_ENVELOPE_SKEW = 2.5
#: Dynamic range of RF data's log compression when none is given, in dB.
DEFAULT_ENVELOPE_DB = 60.0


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

    - ``envelope_db`` given: the pixels are a linear envelope (amplitude, as Field II, k-Wave
      or a beamformer give it before log compression), compressed as ``20 log10(a / peak)``
      with ``envelope_db`` dB of dynamic range onto 0-255 (the peak is the stream's largest
      value so far, or the whole file's after :meth:`calibrate`).

    - ``rf`` true: the pixels are RF samples, one scan line a column (the samples down the
      rows, as Field II, MUST or a beamformer lay them out): the envelope is taken first,
      ``|hilbert|`` along each column, then compressed as above (60 dB unless ``envelope_db``).

    Without them, a first frame whose grey levels are strongly skewed is noted as a likely
    linear envelope (:data:`LINEAR_ENVELOPE_SKEW`), and one of signed, zero-mean samples as
    likely RF; nothing else changes.

    Non-finite pixels are left as they are (the caller decides what a NaN frame means) and
    do not enter the range.
    """

    def __init__(self, envelope_db: float | None = None, rf: bool = False) -> None:
        if envelope_db is not None and not (
            isinstance(envelope_db, int | float) and not isinstance(envelope_db, bool) and 1.0 <= envelope_db <= 200.0
        ):
            raise ValueError(f"envelope_db must be a dynamic range in dB within [1, 200], got {envelope_db!r}")
        self.rf = bool(rf)
        if self.rf and envelope_db is None:
            envelope_db = DEFAULT_ENVELOPE_DB
        self.envelope_db = None if envelope_db is None else float(envelope_db)
        self.envelope_peak: float | None = None
        self.int_full_scale: float | None = None
        self.float_range: tuple[float, float] | None = None
        self._looked = False

    def calibrate(self, array: np.ndarray) -> None:
        """Fix the mapping from a whole stack of frames (any leading shape)."""
        a = np.asarray(array)
        if a.size == 0:
            return
        if self.rf:
            return  # the envelope's peak is known frame by frame (the transform of a whole file is not taken)
        if self.envelope_db is not None and a.dtype != np.bool_:
            finite = a[np.isfinite(a)] if np.issubdtype(a.dtype, np.floating) else a
            if finite.size:
                self.envelope_peak = max(float(finite.max()), 0.0) or None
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
        if self.envelope_db is not None and a.dtype != np.bool_:
            if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
                raise TypeError(f"unsupported pixel type {a.dtype}; expected an integer, float or bool image")
            if self.rf:
                return self._compress(_envelope(a), rf=True)
            return self._compress(a)
        if a.dtype == np.uint8:
            return a, []
        if a.dtype == np.bool_:
            return a.astype(np.uint8) * np.uint8(255), []
        out, notes = self._scaled(a)
        if not self._looked:  # the first frame only: a hint, never a change
            self._looked = True
            skew = _skewness(a)
            if _looks_like_rf(a):
                notes.append(IntensityNote("rf", (
                    "the pixels are signed and zero-mean, as RF samples are; if they are RF with one scan line "
                    "a column, ?rf=1 takes their envelope and log-compresses it (&envelope_db=D, 60 dB by default)")))  # fmt: skip
            elif skew > LINEAR_ENVELOPE_SKEW:
                notes.append(IntensityNote("linear", (
                    f"the pixels are skewed (skewness {skew:.1f}) as in a linear envelope, where log-compressed "
                    "B-mode stays under ~2; if these are envelope amplitudes, ?envelope_db=60 log-compresses "
                    "them (the dynamic range in dB)")))  # fmt: skip
        return out, notes

    def _compress(self, a: np.ndarray, rf: bool = False) -> tuple[np.ndarray, list[IntensityNote]]:
        """Log compression of a linear envelope onto 0-255 (see the class docstring)."""
        assert self.envelope_db is not None
        notes = (
            [IntensityNote("rf", "RF samples: envelope taken along each column (|Hilbert transform|)")] if rf else []
        )
        x = a.astype(np.float32)
        finite = x[np.isfinite(x)] if np.issubdtype(a.dtype, np.floating) else x
        if finite.size and float(finite.min()) < 0.0:
            notes.append(IntensityNote("envelope-negative", (
                f"negative values (min {float(finite.min()):g}) in an envelope clipped to 0: RF data needs its "
                "envelope (|Hilbert transform|) taken first")))  # fmt: skip
        peak = float(finite.max()) if finite.size else 0.0
        if peak > 0.0 and (self.envelope_peak is None or peak > self.envelope_peak):
            self.envelope_peak = peak
        ref = self.envelope_peak or 1.0
        notes.append(IntensityNote("envelope", (
            f"pixels log-compressed as a linear envelope: 0 dB at {ref:g}, {self.envelope_db:g} dB of dynamic "
            "range onto 0-255")))  # fmt: skip
        floor = ref * 10.0 ** (-self.envelope_db / 20.0)
        with np.errstate(invalid="ignore"):
            level_db = 20.0 * np.log10(np.maximum(x, np.float32(floor)) / np.float32(ref))
        return np.clip((level_db + self.envelope_db) * (255.0 / self.envelope_db), 0.0, 255.0), notes

    def _scaled(self, a: np.ndarray) -> tuple[np.ndarray, list[IntensityNote]]:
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


def _envelope(a: np.ndarray) -> np.ndarray:
    """|analytic signal| of RF samples along each column (axis 0) of a 2-D frame."""
    from scipy.signal import hilbert

    if a.ndim != 2:
        raise TypeError(f"RF frames must be 2-D (samples, scan lines), got shape {a.shape}")
    x = a.astype(np.float32)
    x[~np.isfinite(x)] = 0.0
    return np.abs(hilbert(x, axis=0)).astype(np.float32)


def _looks_like_rf(a: np.ndarray) -> bool:
    """Signed samples with a mean near zero and extremes of both signs alike (RF, not decibels)."""
    if not (np.issubdtype(a.dtype, np.signedinteger) or np.issubdtype(a.dtype, np.floating)) or a.size < 100:
        return False
    v = np.asarray(a, np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size < 100:
        return False
    lo, hi, std = float(v.min()), float(v.max()), float(v.std())
    return lo < 0.0 < hi and std > 0.0 and abs(float(v.mean())) < 0.05 * std and min(-lo, hi) > 0.5 * max(-lo, hi)


def _skewness(a: np.ndarray) -> float:
    """Skewness of a frame's finite, positive pixels (every other row and column; 0 if too few)."""
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        return 0.0
    v = np.asarray(a[::2, ::2] if a.ndim >= 2 else a, np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size and v.min() < 0.0:
        return 0.0  # decibels or signed data: not an envelope
    v = v[v > 0.0]
    if v.size < 100:
        return 0.0
    std = float(v.std())
    return float(((v - v.mean()) ** 3).mean() / std**3) if std > 0.0 else 0.0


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

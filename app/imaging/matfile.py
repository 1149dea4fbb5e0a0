"""MATLAB ``.mat`` files of frames: what MATLAB / Octave simulators (Field II, k-Wave, MUST, USTB) save.

A ``.mat`` file (MATLAB v4 to v7, read by ``scipy.io.loadmat``) holds the same arrays as an
``.npz`` of :class:`~app.imaging.sources.NpzReader`: ``frames`` (or another name of
:data:`~app.imaging.sources.FRAME_KEYS`, or the file's only image stack), optional ``masks``,
``timestamps_s`` and ``fps``. The difference is the axis order:

- MATLAB and Octave keep a stack of frames as ``H × W × N`` (``frames(:, :, k)`` is frame k;
  colour ``H × W × 3 × N``), so the frame axis is the last one;
- ``scipy.io.savemat`` writes numpy's ``N × H × W`` as it is.

The header says which program wrote the file (scipy writes ``Platform: posix`` or ``nt``), and
the layout follows from it, logged; ``layout=hwn`` or ``layout=nhw`` (URI option
``?layout=...``) says it outright. In a MATLAB-written file an 8-bit ``H × W × 3`` array is one
colour image, as ``imread`` gives it (logged); ``layout=hwc`` says so for any file, and
``layout=hwn`` reads it as three frames. A 2-D array at least 8 × 8 is one frame, a vector (``N × 1``) a
column of per-frame values. Cells, structs, strings and complex data (IQ or RF, not B-mode) are not
frames. MATLAB v7.3 files are HDF5 and are read frame by frame by ``app.imaging.hdf5``, always in
MATLAB's order; there too an 8-bit ``H × W × 3`` variable is one colour image unless ``layout=hwn``.

A v4–v7 file is read whole (MATLAB compresses each variable), so it must fit in memory.
"""

from __future__ import annotations

import logging
import re
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import SourceError
from app.imaging.sources import NpzReader, ReplaySource

log = logging.getLogger(__name__)

#: Axis orders a ``.mat`` array may have: frame axis last (MATLAB) or first (numpy), or one
#: colour image ``H × W × 3`` (what MATLAB's ``imread`` gives).
LAYOUTS = ("hwn", "nhw", "hwc")
#: A 2-D array is one frame when both sides have at least this many pixels (else a table).
MIN_FRAME_SIDE = 8
#: ``scipy.io.savemat`` writes ``Platform: <os.name>,`` in the header; MATLAB writes its arch.
_SCIPY_HEADER = re.compile(rb"Platform: (posix|nt),")


def mat_layout(header: bytes) -> str:
    """The layout a ``.mat`` file's writer uses: ``"nhw"`` for scipy, ``"hwn"`` otherwise."""
    return "nhw" if _SCIPY_HEADER.search(header or b"") else "hwn"


def read_mat(path: Path, layout: str | None = None) -> dict[str, np.ndarray]:
    """The numeric arrays of a ``.mat`` file with the frame axis first.

    Raises
    ------
    SourceError
        If the file is missing, truncated, HDF5 (v7.3), or ``layout`` is not one of
        :data:`LAYOUTS`.
    """
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    if layout is not None and layout not in LAYOUTS:
        raise SourceError(f"{path}: layout={layout!r}; expected one of {', '.join(LAYOUTS)}")
    try:
        raw = loadmat(path, squeeze_me=False, chars_as_strings=True)
    except FileNotFoundError:
        raise SourceError(f"{path}: no such file") from None
    except NotImplementedError:
        raise SourceError(
            f"{path}: a MATLAB v7.3 (HDF5) file; open it as a source (app.imaging.hdf5 reads it frame by frame)"
        ) from None
    except (MatReadError, ValueError, TypeError, OSError, EOFError, zlib.error, IndexError) as exc:
        raise SourceError(
            f"{path}: cannot read this .mat file ({type(exc).__name__}: {exc}); it may be truncated or "
            "not a MATLAB file — re-save or re-copy it"
        ) from None
    header = raw.get("__header__", b"")
    chosen = layout or mat_layout(header if isinstance(header, bytes) else b"")
    arrays: dict[str, np.ndarray] = {}
    complex_names = []
    for name, value in raw.items():
        if name.startswith("__") or not isinstance(value, np.ndarray):
            continue
        if value.dtype.kind == "c":
            complex_names.append(name)
            continue
        if value.dtype.kind not in "biuf" or value.size == 0:
            continue  # cells, structs, strings
        if layout is None and chosen == "hwn" and looks_like_one_colour_image(value.shape, value.dtype):
            log.info("%s: %r %s is read as one colour image (MATLAB's imread layout); say ?layout=hwn if it "
                     "holds %d frames", path, name, value.shape, value.shape[-1])  # fmt: skip
            arrays[name] = _frame_axis_first(value, "hwc")
            continue
        arrays[name] = _frame_axis_first(value, chosen)
    if complex_names:
        log.warning("%s: %s complex (IQ or RF data?), not B-mode frames; skipped", path, ", ".join(complex_names))
    if not arrays:
        names = sorted(k for k in raw if not k.startswith("__"))
        hint = "; complex arrays are IQ or RF data: save B-mode frames, e.g. 20*log10(abs(IQ))" if complex_names else ""
        raise SourceError(f"{path}: no real-valued array in this .mat file (variables: {names or 'none'}){hint}")
    stack = next((a for a in arrays.values() if a.ndim in (3, 4)), None)
    if stack is not None:
        how = "given" if layout else ("numpy's order (written by scipy)" if chosen == "nhw" else "MATLAB's order")
        log.info("%s: frame axis %s (%s); say ?layout=hwn or nhw to change it", path,
                 "last" if chosen == "hwn" else "first", how)  # fmt: skip
    return arrays


def looks_like_one_colour_image(shape: tuple[int, ...], dtype: np.dtype) -> bool:
    """An 8-bit ``H × W × 3`` array (MATLAB's shape): what ``imread`` gives (a simulator's 3-frame stack is
    rarely 8-bit)."""
    return len(shape) == 3 and dtype == np.uint8 and shape[-1] == 3 and min(shape[:2]) >= MIN_FRAME_SIDE


def _frame_axis_first(a: np.ndarray, layout: str) -> np.ndarray:
    """``a`` as frames (N, H, W[, C]), a per-frame vector (N,), or a scalar."""
    if layout == "hwc" and a.ndim == 3:
        return np.ascontiguousarray(a[np.newaxis])  # one colour image
    if a.ndim == 2 and 1 in a.shape:
        return a.reshape(-1) if a.size > 1 else a.reshape(())
    if a.ndim == 2 and min(a.shape) >= MIN_FRAME_SIDE:
        return np.ascontiguousarray(a[np.newaxis])
    if a.ndim in (3, 4) and layout == "hwn":
        return np.ascontiguousarray(np.moveaxis(a, -1, 0))
    return np.ascontiguousarray(a)


class MatSource(ReplaySource):
    """Replay of a MATLAB ``.mat`` file of frames (see the module docstring), at its ``fps`` or 30 fps."""

    def __init__(self, path: str | Path, layout: str | None = None, **options: Any):
        """``layout``: ``"hwn"`` or ``"nhw"`` (default: from the header); ``options``: :class:`ReplaySource`'s."""
        path = Path(path)
        if layout is not None and layout not in LAYOUTS:
            raise SourceError(f"{path}: layout={layout!r}; expected one of {', '.join(LAYOUTS)}")
        super().__init__(str(path), lambda: _mat_reader(path, layout), **options)


def _mat_reader(path: Path, layout: str | None):
    from app.imaging.hdf5 import HdfReader, is_matlab_v73

    try:
        v73 = is_matlab_v73(path)
    except OSError:
        v73 = False  # read_mat names what is wrong
    if v73:  # HDF5 behind a MAT header: read frame by frame; the axis order is MATLAB's
        if layout == "nhw":
            log.warning("%s: a MATLAB v7.3 file is always in MATLAB's order; layout=nhw ignored", path)
        return HdfReader(path, colour_image={"hwc": True, "hwn": False}.get(layout or ""))
    return NpzReader(path, read_mat(path, layout))

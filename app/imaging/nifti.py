"""NIfTI files of frames (``.nii``, ``.nii.gz``): what research pipelines and simulators built on
ITK, SimpleITK, nibabel or MONAI save, and what 3D Slicer exports. Replayed as the other image
sequences are (:class:`~app.imaging.sequences.SequenceSource`).

Read with nibabel. The voxel axes are taken as ITK takes them: ``i`` the columns, ``j`` the
rows, then the frames, so frame ``k`` is ``data[:, :, k].T`` (as SimpleITK's
``GetArrayFromImage`` gives it): ``layout="whn"``, logged. A file written straight from a numpy
stack of ``rows × cols × N`` (``nibabel.Nifti1Image(frames, affine)``, as MONAI keeps it) has the
rows first: say ``layout="hwn"`` (URI ``?layout=hwn``), or its frames come out transposed. The frame axis is the third (a stack, ``x × y × N``) or, for a
time series as the standard lays it out, the fourth with a third of one (``x × y × 1 × T``);
then ``pixdim[4]`` (in the header's time unit) paces the replay. A 2-D file is one frame;
RGB files (datatype ``RGB24`` / ``RGBA32``, or a fifth axis of 3 or 4 values) are colour frames.
Volumes (``x × y × z × T`` with both above one) are refused: slice them first. Scale factors
(``scl_slope``, ``scl_inter``) are applied.

``meta["pixel_spacing_mm"]`` (rows, columns) comes from ``pixdim[2]``, ``pixdim[1]`` when the
header's space unit is known. Masks: a file beside it named ``NAME_mask.nii[.gz]`` (or another
of :data:`~app.imaging.sources.MASK_SUFFIXES`, such as 3D Slicer's ``NAME-label``), of the same
frames. An uncompressed file is memory-mapped; a ``.nii.gz`` is decompressed whole at open.

Only the header is parsed; nothing in a file is evaluated.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import SourceError
from app.imaging.sequences import ImageSequence

log = logging.getLogger(__name__)

#: Voxel axes of a frame: ``"whn"`` (ITK's: i the columns, j the rows) or ``"hwn"`` (rows first).
LAYOUTS = ("whn", "hwn")
#: Space units of ``xyzt_units`` (as nibabel names them) in mm.
_SPACE_MM = {"meter": 1000.0, "mm": 1.0, "micron": 0.001}
#: Time units of ``xyzt_units`` in s.
_TIME_S = {"sec": 1.0, "msec": 1e-3, "usec": 1e-6}


def check_layout(path: Path, layout: str | None) -> None:
    """Refuse a ``layout`` that is not one of :data:`LAYOUTS`."""
    if layout is not None and layout not in LAYOUTS:
        raise SourceError(f"{path}: layout={layout!r}; expected one of {', '.join(LAYOUTS)}")


def _load(path: Path):
    try:
        import nibabel
    except ImportError:  # pragma: no cover - a dependency of the project
        raise SourceError("NIfTI files need nibabel: pip install 'nibabel>=5'") from None
    if not path.is_file():
        raise SourceError(f"{path}: no such file")
    try:
        image = nibabel.load(path, mmap="r")
    except Exception as exc:  # noqa: BLE001 - nibabel raises many types for a bad file
        raise SourceError(
            f"{path}: not a readable NIfTI file ({type(exc).__name__}: {exc}); re-export or re-copy it"
        ) from None
    if not isinstance(image, nibabel.Nifti1Image | nibabel.Nifti2Image):
        raise SourceError(f"{path}: a {type(image).__name__}, not a NIfTI image")
    return image


def _as_frames(path: Path, data: np.ndarray, rows_first: bool = False) -> np.ndarray:
    """Voxel array ``(x, y[, z[, t[, c]]])`` -> frames ``(N, rows, cols[, C])``, a view where possible;
    ``rows_first``: the voxel array is ``(rows, cols, ...)``."""
    colour = False
    if data.dtype.names:  # RGB24 / RGBA32: a structured array of uint8 fields
        data, colour = np.stack([data[name] for name in data.dtype.names], axis=-1), True
    elif data.ndim == 5 and data.shape[4] in (3, 4):  # vector intent: the fifth axis holds the channels
        colour = True
    spatial = data.shape[:-1] if colour else data.shape
    if len(spatial) == 2:  # one frame
        data = data[:, :, np.newaxis]
    elif len(spatial) == 4:  # x × y × z × t: a time series of 2-D frames has z = 1
        x, y, z, t = spatial
        if z != 1 and t != 1:
            raise SourceError(
                f"{path}: a series of volumes ({x} × {y} × {z} × {t}); expected 2-D frames (x × y × N or "
                "x × y × 1 × T): save one slice"
            )
        data = data[:, :, 0] if z == 1 else data[:, :, :, 0]
    elif len(spatial) != 3:
        raise SourceError(f"{path}: data of shape {data.shape}; expected 2-D frames (x × y × N or x × y × 1 × T)")
    frames = np.moveaxis(data, 2, 0)  # (x, y, N[, C]) -> (N, x, y[, C])
    return frames if rows_first else frames.swapaxes(1, 2)


def read_nifti(path: Path, layout: str | None = None) -> ImageSequence:
    """The frames of a NIfTI file (see the module docstring), with their times and pixel spacing.

    ``layout``: one of :data:`LAYOUTS`; default ``"whn"`` (ITK's order), logged.
    """
    check_layout(path, layout)
    image = _load(path)
    header = image.header
    try:
        data = np.asanyarray(image.dataobj)  # a memory map when stored raw and unscaled
    except Exception as exc:  # noqa: BLE001 - truncated data, a bad gzip stream
        raise SourceError(
            f"{path}: cannot read the image data ({type(exc).__name__}: {exc}); the file may be truncated"
        ) from None
    rows_first = layout == "hwn"
    frames = _as_frames(path, data, rows_first)
    if layout is None:
        log.info("%s: voxel axes i = columns, j = rows (ITK's order); say ?layout=hwn if the rows come first", path)
    space, time = header.get_xyzt_units()
    zooms = [float(z) for z in header.get_zooms()]
    meta: dict[str, Any] = {}
    space_mm = _SPACE_MM.get(space)
    if space_mm is not None and len(zooms) >= 2 and zooms[0] > 0 and zooms[1] > 0:
        row_mm, col_mm = (zooms[0], zooms[1]) if rows_first else (zooms[1], zooms[0])
        meta["pixel_spacing_mm"] = (row_mm * space_mm, col_mm * space_mm)
    timestamps = None
    time_s = _TIME_S.get(time)
    if data.ndim >= 4 and data.shape[3] > 1 and len(zooms) >= 4 and time_s is not None and zooms[3] > 0:
        timestamps = np.arange(len(frames)) * (zooms[3] * time_s)
    return ImageSequence(frames, timestamps, None, None, meta)

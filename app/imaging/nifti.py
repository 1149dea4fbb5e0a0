"""NIfTI files of frames (``.nii``, ``.nii.gz``): what research pipelines and simulators built on
ITK, SimpleITK, nibabel or MONAI save, and what 3D Slicer exports.

Read with nibabel. The voxel axes are taken as ITK takes them: ``i`` the columns, ``j`` the
rows, then the frames, so frame ``k`` is ``data[:, :, k].T`` (as SimpleITK's
``GetArrayFromImage`` gives it). The frame axis is the third (a stack, ``x × y × N``) or, for a
time series as the standard lays it out, the fourth with a third of one (``x × y × 1 × T``);
then ``pixdim[4]`` (in the header's time unit) paces the replay. A 2-D file is one frame;
RGB files (datatype ``RGB24`` / ``RGBA32``, or a fifth axis of 3 or 4 values) are colour frames.
Volumes (``x × y × z × T`` with both above one) are refused: slice them first. Scale factors
(``scl_slope``, ``scl_inter``) are applied.

``meta["pixel_spacing_mm"]`` (rows, columns) comes from ``pixdim[2]``, ``pixdim[1]`` when the
header's space unit is known. Masks: a file beside it named ``NAME_mask.nii[.gz]`` (or another
of :data:`~app.imaging.sources.MASK_SUFFIXES`, such as 3D Slicer's ``NAME-label``), of the same
frames. An uncompressed file is memory-mapped; a ``.nii.gz`` is decompressed whole at open.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import SourceError
from app.imaging.sources import MASK_SUFFIXES, NIFTI_SUFFIXES, FrameReader, RawItem, ReplaySource, split_name

log = logging.getLogger(__name__)

#: ``xyzt_units`` space codes (NIfTI-1) and their size in mm.
_SPACE_MM = {1: 1000.0, 2: 1.0, 3: 0.001}  # metre, mm, micron
#: ``xyzt_units`` time codes and their size in s.
_TIME_S = {8: 1.0, 16: 1e-3, 24: 1e-6}  # s, ms, us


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


def _as_frames(path: Path, data: np.ndarray) -> np.ndarray:
    """Voxel array ``(x, y[, z[, t[, c]]])`` -> frames ``(N, rows, cols[, C])``, a view where possible."""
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
    return np.moveaxis(data, 2, 0).swapaxes(1, 2)  # (x, y, N[, C]) -> (N, y, x[, C])


class NiftiReader(FrameReader):
    """The frames of a NIfTI file (see the module docstring)."""

    channel_order = "rgb"

    def __init__(self, path: Path):
        self.path = path
        image = _load(path)
        header = image.header
        try:
            data = np.asanyarray(image.dataobj)  # a memory map when stored raw and unscaled
        except Exception as exc:  # noqa: BLE001 - truncated data, a bad gzip stream
            raise SourceError(
                f"{path}: cannot read the image data ({type(exc).__name__}: {exc}); the file may be truncated"
            ) from None
        self.frames = _as_frames(path, data)
        space, time = header.get_xyzt_units()
        codes = {"meter": 1, "mm": 2, "micron": 3, "sec": 8, "msec": 16, "usec": 24}
        zooms = [float(z) for z in header.get_zooms()]
        self.meta: dict[str, Any] = {}
        space_mm = _SPACE_MM.get(codes.get(space, 0))
        if space_mm is not None and len(zooms) >= 2 and zooms[0] > 0 and zooms[1] > 0:
            self.meta["pixel_spacing_mm"] = (zooms[1] * space_mm, zooms[0] * space_mm)
        self.native_fps = None
        time_s = _TIME_S.get(codes.get(time, 0))
        if data.ndim >= 4 and data.shape[3] > 1 and len(zooms) >= 4 and time_s is not None and zooms[3] > 0:
            self.native_fps = 1.0 / (zooms[3] * time_s)
        self.masks = self._find_masks()

    def _find_masks(self) -> np.ndarray | None:
        stem = split_name(self.path)[0]
        for end in MASK_SUFFIXES:
            for suffix in NIFTI_SUFFIXES:
                candidate = self.path.with_name(f"{stem}{end}{suffix}")
                if not candidate.is_file():
                    continue
                masks = _as_frames(candidate, np.asanyarray(_load(candidate).dataobj))
                if masks.shape[:3] != self.frames.shape[:3]:
                    raise SourceError(
                        f"{candidate}: masks {masks.shape[:3]} do not match the frames {self.frames.shape[:3]} "
                        f"of {self.path.name}"
                    )
                log.info("%s: masks from %s", self.path, candidate.name)
                return masks
        return None

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def calibrate(self, normalizer) -> None:
        normalizer.calibrate(self.frames)

    def get(self, index: int) -> RawItem | None:
        if index >= len(self):
            return None
        image = np.ascontiguousarray(self.frames[index])
        mask = None if self.masks is None else (np.asarray(self.masks[index]) != 0).astype(np.uint8)
        ts = None if self.native_fps is None else index / self.native_fps
        return RawItem(image=image, timestamp_s=ts, mask=mask, meta=dict(self.meta))


class NiftiSource(ReplaySource):
    """Replay of a NIfTI file of frames (see :class:`NiftiReader`), at its ``pixdim[4]`` or 30 fps."""

    def __init__(self, path: str | Path, **options: Any):
        """``options``: :class:`ReplaySource`'s (``fps``, ``loop``, ``paused``)."""
        path = Path(path)
        super().__init__(str(path), lambda: NiftiReader(path), **options)

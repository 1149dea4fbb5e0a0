"""HDF5 files of frames (``.h5``, ``.hdf5``) and MATLAB v7.3 ``.mat`` files, which are HDF5.

Simulators written in Python (h5py) and k-Wave store frames in HDF5; MATLAB saves a variable
over 2 GB, or with ``-v7.3``, in an HDF5 file behind a 512-byte MAT header. The datasets are
found anywhere in the file's groups, with the npz's names (:data:`~app.imaging.sources.FRAME_KEYS`,
``masks``, ``timestamps_s``, ``fps``; an ``fps`` attribute also counts), or the file's only
image stack. Frames are read one at a time, so a long file is never held whole.

Axis order: an HDF5 file from Python holds a stack as ``N × H × W``. MATLAB writes its
column-major arrays as they lie in memory, so h5py shows ``frames(:, :, k)`` of an
``H × W × N`` variable as ``N × W × H``: each frame is transposed back. An 8-bit ``H × W × 3``
MATLAB variable is one colour image (what ``imread`` gives; logged), unless the caller says it
holds three frames. MATLAB's cells, structs, strings and complex arrays (compound real /
imaginary) are not frames.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import SourceError
from app.imaging.sources import FRAME_KEYS, NpzReader, ReplaySource

log = logging.getLogger(__name__)

#: Name suffixes read as HDF5 (a ``.mat`` is read here when it is v7.3).
HDF5_EXTENSIONS = (".h5", ".hdf5", ".he5", ".hdf")
#: Frames sampled evenly through a file to fix its grey-level mapping (not the whole file).
CALIBRATION_FRAMES = 64
_NAMES = (*FRAME_KEYS, "masks", "mask", "timestamps_s", "fps", "volunteer", "labeled", "condition")
_NOT_FRAMES = {"cell", "char", "struct", "function_handle"}  # MATLAB_class values


class _Stack:
    """A frame stack on disk: ``stack[i]`` reads frame i (transposed for MATLAB)."""

    def __init__(self, dataset, matlab: bool):
        self._ds, self._matlab = dataset, matlab
        n, *rest = dataset.shape
        self.shape = (n, *(reversed(rest) if matlab else rest))
        self.ndim, self.dtype = len(self.shape), np.dtype(dataset.dtype)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index: int) -> np.ndarray:
        frame = self._ds[int(index)]
        return np.ascontiguousarray(frame.T) if self._matlab else frame


def is_matlab_v73(path: Path) -> bool:
    """Whether ``path`` is a MATLAB v7.3 file (an HDF5 file behind a MAT header)."""
    with open(path, "rb") as f:
        return f.read(10) == b"MATLAB 7.3"


def _datasets(h5file) -> dict[str, Any]:
    """Numeric datasets of the file, by path."""
    import h5py

    found: dict[str, Any] = {}

    def visit(name: str, obj) -> None:
        if not isinstance(obj, h5py.Dataset) or obj.dtype.kind not in "biuf" or obj.size == 0:
            return  # groups, references (MATLAB cells), compound (MATLAB complex), strings
        cls = obj.attrs.get("MATLAB_class", b"")
        cls = cls.decode() if isinstance(cls, bytes) else str(cls)
        if cls in _NOT_FRAMES or name.startswith("#refs#"):
            return
        found[name] = obj

    h5file.visititems(visit)
    return found


def _by_name(datasets: dict[str, Any], path: Path) -> dict[str, Any]:
    """Datasets keyed by their own name (the last path part); the same name twice is refused."""
    out: dict[str, Any] = {}
    for full, ds in datasets.items():
        name = full.rsplit("/", 1)[-1]
        if name in out and name in _NAMES:
            raise SourceError(f"{path}: two datasets named {name!r} ({sorted(k for k in datasets if k.endswith(name))});"
                              " keep one")  # fmt: skip
        out.setdefault(name, ds)
    return out


class HdfReader(NpzReader):
    """The frames of an HDF5 file or a MATLAB v7.3 file (see the module docstring)."""

    def __init__(self, path: Path, colour_image: bool | None = None):
        """``colour_image``: whether an 8-bit ``H × W × 3`` MATLAB variable is one colour image (True) or
        three frames (False); None: one image, logged (MATLAB's ``imread`` layout)."""
        try:
            import h5py
        except ImportError:  # pragma: no cover - a dependency of the project
            raise SourceError("HDF5 files need h5py: pip install h5py") from None
        if not path.is_file():
            raise SourceError(f"{path}: no such file")
        try:
            self._file = h5py.File(path, "r")
        except OSError as exc:
            raise SourceError(
                f"{path}: cannot read this HDF5 file ({exc}); it may be truncated or not HDF5 — re-save or re-copy it"
            ) from None
        try:
            matlab = is_matlab_v73(path)
            arrays = self._arrays(_by_name(_datasets(self._file), path), matlab, path, colour_image)
            super().__init__(path, arrays)
            if self.native_fps is None:  # an ``fps`` attribute of the frames or of the file
                fps = self.frames._ds.attrs.get("fps") if isinstance(self.frames, _Stack) else None
                fps = self._file.attrs.get("fps") if fps is None else fps
                if fps is not None:
                    self.native_fps = self._check_fps(np.asarray(fps))
        except BaseException:
            self._file.close()
            raise

    @staticmethod
    def _arrays(named: dict[str, Any], matlab: bool, path: Path, colour_image: bool | None) -> dict[str, Any]:
        from app.imaging.matfile import looks_like_one_colour_image

        if not named:
            raise SourceError(f"{path}: no numeric dataset in this HDF5 file")
        arrays: dict[str, Any] = {}
        for name, ds in named.items():
            matlab_shape = tuple(reversed(ds.shape))
            if matlab and colour_image is not False and looks_like_one_colour_image(matlab_shape, ds.dtype):
                if colour_image is None:
                    log.info("%s: %r %s is read as one colour image (MATLAB's imread layout); say ?layout=hwn if it "
                             "holds 3 frames", path, name, matlab_shape)  # fmt: skip
                arrays[name] = np.ascontiguousarray(ds[()].T)[np.newaxis]  # (1, H, W, 3)
            elif ds.ndim in (3, 4):
                arrays[name] = _Stack(ds, matlab)
            elif ds.ndim == 2 and min(ds.shape) >= 8 and name not in ("timestamps_s", "volunteer", "labeled"):
                frame = ds[()]
                arrays[name] = (frame.T if matlab else frame)[np.newaxis]  # one frame
            elif ds.size <= 10_000_000:  # per-frame vectors and scalars, read whole
                arrays[name] = np.asarray(ds[()]).reshape(-1) if ds.size > 1 else np.asarray(ds[()]).reshape(())
        if matlab:
            log.info("%s: a MATLAB v7.3 file; frames transposed back from MATLAB's column-major order", path)
        return arrays

    def calibrate(self, normalizer) -> None:
        n = len(self)
        picks = np.unique(np.linspace(0, n - 1, min(n, CALIBRATION_FRAMES)).round().astype(int))
        normalizer.calibrate(np.stack([self.frames[int(i)] for i in picks]))

    def close(self) -> None:
        f, self._file = getattr(self, "_file", None), None
        if f is not None:
            f.close()


class HdfSource(ReplaySource):
    """Replay of an HDF5 or MATLAB v7.3 file of frames (see :class:`HdfReader`)."""

    def __init__(self, path: str | Path, **options: Any):
        """``options``: :class:`ReplaySource`'s (``fps``, ``loop``, ``paused``, ``keep_doubtful``)."""
        path = Path(path)
        super().__init__(str(path), lambda: HdfReader(path), **options)

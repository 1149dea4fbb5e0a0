"""Frame sources behind one factory: files, image folders, recordings, cameras, and dispatch.

``open_source(uri)`` turns a URI into an opened :class:`~app.imaging.source.FrameSource`:

========================  =====================================================================
URI                       Source
========================  =====================================================================
``sim:...``               the forearm simulator coupled to the twin (``app.imaging.sim_source``)
``PATH.npz``              ``frames`` (N, H, W[, C]), optional ``masks``, ``timestamps_s``, ``fps``
``PATH.npy``              one array of frames (N, H, W[, C]) or one frame (H, W)
``PATH.mp4`` (any video)  OpenCV ``VideoCapture``, replayed at the file's fps
``PATH.mha`` / ``.nrrd``  a MetaImage / NRRD sequence (PLUS, Slicer; ``app.imaging.sequences``)
``PATH.nii[.gz]``         a NIfTI file of frames (``app.imaging.nifti``), ``?layout=``
``PATH.mat``              a MATLAB / Octave file of frames (``app.imaging.matfile``), ``?layout=``
``PATH.dcm``              a DICOM ultrasound image or cine loop (``app.imaging.dicom``)
``PATH.h5`` / ``.hdf5``   an HDF5 file of frames, also MATLAB v7.3 ``.mat`` (``app.imaging.hdf5``)
``PATH.png`` / ``.tif``   one image; a multi-page TIFF gives one frame per page
``DIR/``                  a folder of images (recursively, natural order; ``X_mask.png`` = mask)
``DIR/`` of DICOM images  one series of single-frame DICOM files (``app.imaging.dicom``), ``?crop=``
``DIR/`` with manifest    a session recording (``app.imaging.recording``)
``igtl://HOST[:PORT]``    an OpenIGTLink client (``app.imaging.igtl``), ``?device=NAME``
``camera:N``              a frame grabber / camera via OpenCV ``VideoCapture(N)``
========================  =====================================================================

File sources take, in the URI or as keyword arguments:

- ``?fps=F`` (0 = as fast as possible), ``?loop=1``, ``?paused=1``;
- ``?mask_label=N``: the vein's value where the masks are label maps of several structures;
- ``?envelope_db=D``: the frames are a linear envelope, log-compressed with D dB of dynamic range;
- ``?rf=1``: the frames are RF samples, one scan line a column, whose envelope is taken first;
- ``?pixel_spacing_mm=R[,C]``: the pixel size in mm, where the file does not say it;

and support ``pause`` / ``resume`` / ``step`` / ``seek`` for
rehearsal. Every source delivers (70, 70) uint8 grey frames: other sizes are resized with
``INTER_AREA`` (``INTER_LINEAR`` where a side is enlarged; logged once, original size in ``Frame.meta["original_shape"]``, the grey
image at that size in ``Frame.meta["native_image"]``), colour is
converted to grey, 16-bit and float images are scaled to 0–255. A frame with NaN or inf
pixels is doubtful: it is dropped (counted in ``status().message``), never passed on.
"""

from __future__ import annotations

import logging
import math
import os
import re
import struct
import threading
import time
import urllib.parse
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import SourceError, SourceTimeoutError
from app.imaging.intensity import IntensityMap
from app.imaging.source import FRAME_SHAPE, Frame, FrameSource, GroundTruth, SourceState, SourceStatus
from app.observe import Listeners

log = logging.getLogger(__name__)

#: Replay rate of files that carry no timing of their own (npz without fps, image folders), in Hz.
DEFAULT_FPS = 30.0
#: Video file extensions handed to OpenCV ``VideoCapture``.
VIDEO_EXTENSIONS = frozenset({".mp4", ".avi", ".mov", ".mkv", ".mpg", ".mpeg", ".m4v", ".wmv", ".webm", ".ogv"})
#: Names an ``.npz`` member holding the frames may have, in order of preference.
FRAME_KEYS = ("frames", "images", "image", "imgs", "frame", "bmode", "b_mode", "ultrasound", "us", "data", "x", "arr_0")
#: Names an ``.npz`` (or ``.mat`` / HDF5) member holding the masks may have, in order of preference;
#: after ``masks`` and ``mask``, a name is taken only when its array has the frames' (N, H, W).
MASK_KEYS = ("masks", "mask", "labels", "label", "gt", "gt_masks", "gt_mask", "ground_truth", "truth", "segmentations",
             "segmentation", "seg", "annotations", "vein_masks", "vein_mask", "veins", "vein", "vessel_masks",
             "vessel_mask", "vessels", "vessel", "lumen", "label_map", "targets", "target", "y")  # fmt: skip
#: Image file extensions read by the folder source (``cv2.imread``).
IMAGE_EXTENSIONS = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"})
#: Decoded bytes of a multi-page TIFF read at once (a chunk of pages, kept until the next chunk).
STACK_CHUNK_BYTES = 32 * 2**20
#: Image sequence files (PLUS, 3D Slicer, ITK) read by ``app.imaging.sequences``.
SEQUENCE_EXTENSIONS = (".mha", ".mhd", ".nrrd", ".nhdr")
#: NIfTI files (ITK, nibabel, MONAI, 3D Slicer) read by ``app.imaging.nifti``; ``.nii.gz`` is one suffix.
NIFTI_SUFFIXES = (".nii", ".nii.gz")
#: What ``open_source`` understands, for error messages.
SUPPORTED_URIS = (
    "sim:..., a .npz or .npy file, a video file (" + ", ".join(sorted(VIDEO_EXTENSIONS)) + "), a MetaImage or NRRD "
    "sequence ("
    + ", ".join(SEQUENCE_EXTENSIONS)
    + "), a NIfTI file (.nii, .nii.gz), a MATLAB .mat file, an HDF5 file (.h5), a DICOM file (.dcm), "
    "an image file or multi-page TIFF, a folder of images or of one DICOM series, a recording folder, igtl://HOST[:PORT][?device=NAME], "
    "camera:N"
)

StatusListener = Callable[[SourceStatus], None]


# --------------------------------------------------------------------------------------------
# Image normalisation
# --------------------------------------------------------------------------------------------


class NonFiniteFrameError(SourceError):
    """A frame holds NaN or inf pixels; it is dropped, never passed on."""


def natural_key(text: str) -> list:
    """Sort key ordering ``img2`` before ``img10``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]


def mask_centroid_px(mask: np.ndarray) -> tuple[float, float] | None:
    """Centroid (x = column, y = row) of the nonzero pixels of ``mask``, or ``None`` if empty."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return None
    return float(cols.mean()), float(rows.mean())


class ImageNormalizer:
    """Turns the arrays a source receives into (70, 70) uint8 grey frames.

    The intensity mapping of 16-bit and float images is chosen from the first frame (or
    from a whole file with :meth:`calibrate`) and kept, widened only when a later frame
    exceeds it, so that the brightness of a stream does not flicker from frame to frame.

    Parameters
    ----------
    uri : str
        The source, for log lines and errors.
    channel_order : {"bgr", "rgb"}
        Channel order of colour arrays (OpenCV reads BGR; npz and OpenIGTLink carry RGB).
    mask_label : int, optional
        The vein's value in label-map masks; ``None``: every non-zero label is vein
        (:func:`binarize_mask`), logged once if the first masks hold several (:class:`LabelWatch`).
    envelope_db : float, optional
        The frames are a linear envelope: log-compress them with this dynamic range in dB
        (:class:`~app.imaging.intensity.IntensityMap`).
    rf : bool
        The frames are RF samples, one scan line a column: take their envelope first.
    roi : (x0, y0, x1, y1) or "x0,y0,x1,y1", optional
        Keep only this region of every image, and of every mask drawn on the whole image
        (columns ``x0 <= x < x1``, rows ``y0 <= y < y1``): a frame grabber's or a screen
        recording's ultrasound picture without the scanner's text and scales. Frames carry
        ``meta["crop_px"]`` (x0, y0) and ``meta["uncropped_shape"]``, as a DICOM's region does.
    """

    def __init__(
        self,
        uri: str,
        channel_order: str = "rgb",
        mask_label: int | None = None,
        envelope_db: float | None = None,
        rf: bool = False,
        roi: Any = None,
    ):
        if channel_order not in ("bgr", "rgb"):
            raise ValueError(f"channel_order must be 'bgr' or 'rgb', got {channel_order!r}")
        self.uri = uri
        self.channel_order = channel_order
        self.mask_label = mask_label
        self.roi = check_roi(uri, roi)
        self._labels = LabelWatch()
        self._noted: set[str] = set()
        try:
            self._intensity = IntensityMap(envelope_db, rf=rf)
        except ValueError as exc:
            raise SourceError(f"{uri}: {exc}") from None

    def note_once(self, key: str, message: str) -> None:
        if key not in self._noted:
            self._noted.add(key)
            log.warning("%s: %s", self.uri, message)

    def calibrate(self, array: np.ndarray) -> None:
        """Fix the intensity mapping from a whole stack of frames (any leading shape)."""
        self._intensity.calibrate(array)

    def _scale(self, a: np.ndarray, meta: dict) -> np.ndarray:
        """Map any dtype to float32 0–255 (or return uint8 unchanged)."""
        if np.issubdtype(a.dtype, np.floating):
            finite = np.isfinite(a)
            if not finite.all():
                raise NonFiniteFrameError(f"{self.uri}: frame has {int((~finite).sum())} NaN/inf pixels")
        try:
            out, notes = self._intensity(a)
        except TypeError as exc:
            raise SourceError(f"{self.uri}: {exc}") from None
        for note in notes:
            self.note_once(note.key, note.message)
        if self._intensity.int_full_scale is not None and np.issubdtype(a.dtype, np.integer) and a.dtype.itemsize > 1:
            meta["intensity_full_scale"] = self._intensity.int_full_scale
        if self._intensity.float_range is not None and np.issubdtype(a.dtype, np.floating):
            meta["intensity_range"] = self._intensity.float_range
        if self._intensity.envelope_db is not None:
            meta["envelope_db"], meta["envelope_peak"] = self._intensity.envelope_db, self._intensity.envelope_peak
        return out

    def _to_planar(self, a: np.ndarray, meta: dict) -> np.ndarray:
        """Reduce to (rows, cols) or (rows, cols, channels)."""
        # OpenIGTLink delivers a 2-D frame as (1, rows, cols) (PLUS, Slicer) or (rows, cols, 1)
        # (pyigtl's own 2-D packing), colour as (1, rows, cols, 3): drop the singleton slices.
        while a.ndim > 2 and a.shape[0] == 1:
            a = a[0]
        if a.ndim == 3 and a.shape[-1] == 1:
            a = a[..., 0]
        if a.ndim == 3 and a.shape[-1] not in (3, 4):
            if a.shape[0] in (3, 4) and a.shape[-1] > 4:
                a = np.moveaxis(a, 0, -1)  # channel-first colour
            else:
                k = a.shape[0]
                self.note_once("volume", f"received a volume of {k} slices; using the middle slice {k // 2}")
                meta["volume_slice"] = k // 2
                a = a[k // 2]
                while a.ndim > 2 and a.shape[-1] == 1:
                    a = a[..., 0]
        if a.ndim == 4 and a.shape[0] > 1:
            k = a.shape[0]
            self.note_once("volume", f"received a volume of {k} slices; using the middle slice {k // 2}")
            meta["volume_slice"] = k // 2
            a = a[k // 2]
        if a.ndim == 2 or (a.ndim == 3 and a.shape[-1] in (3, 4)):
            if min(a.shape[:2]) < 1:
                raise SourceError(f"{self.uri}: empty image of shape {a.shape}")
            return a
        raise SourceError(
            f"{self.uri}: cannot read an image of shape {a.shape}; expected (rows, cols), "
            "(rows, cols, 3|4), (1, rows, cols) or (1, rows, cols, 3|4)"
        )

    def __call__(self, array: Any) -> tuple[np.ndarray, dict]:
        """Normalise one image.

        Returns
        -------
        image : ndarray, shape (70, 70), uint8
        meta : dict
            Notes on what was done (``original_shape``, ``converted``, intensity mapping).
            A resized frame also keeps ``native_image``: the grey uint8 image at its own
            size, for work that is more exact there (``venibot segment`` output). A replayed
            file's mask is kept at that size too, as ``native_mask`` ({0, 1} uint8).

        Raises
        ------
        SourceError
            If the array is not an image (wrong rank, object dtype, empty); a subclass if
            it holds NaN or inf pixels (the caller drops the frame).
        """
        a = np.asarray(array)
        if a.dtype == object or a.ndim < 2:
            raise SourceError(f"{self.uri}: cannot read an image of shape {a.shape} and type {a.dtype}")
        meta: dict = {}
        a = self._to_planar(a, meta)
        if self.roi is not None:
            meta["crop_px"], meta["uncropped_shape"] = self.roi[:2], (int(a.shape[0]), int(a.shape[1]))
            a = cut_to_roi(self.uri, a, self.roi, "image")
        if a.ndim == 3 and a.dtype == np.uint8:
            import cv2

            # fast path for 8-bit colour (video, grabbers): OpenCV does the same weights
            self.note_once("colour", "colour frames converted to grey (ITU-R BT.601 weights)")
            meta["converted"] = "colour_to_grey"
            bgr = self.channel_order == "bgr"
            if a.shape[-1] == 3:
                code = cv2.COLOR_BGR2GRAY if bgr else cv2.COLOR_RGB2GRAY
            else:
                code = cv2.COLOR_BGRA2GRAY if bgr else cv2.COLOR_RGBA2GRAY
            a = cv2.cvtColor(np.ascontiguousarray(a), code)
        a = self._scale(a, meta)
        if a.ndim == 3:
            self.note_once("colour", "colour frames converted to grey (ITU-R BT.601 weights)")
            meta["converted"] = "colour_to_grey"
            r, g, b = (2, 1, 0) if self.channel_order == "bgr" else (0, 1, 2)
            a = 0.299 * a[..., r].astype(np.float32) + 0.587 * a[..., g] + 0.114 * a[..., b]
        if a.dtype != np.uint8:
            a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
        if a.shape != FRAME_SHAPE:
            import cv2

            # Area averaging to shrink (moire-free); OpenCV's INTER_AREA enlarges like
            # nearest-neighbour, so a frame smaller along either axis is interpolated.
            shrink = a.shape[0] >= FRAME_SHAPE[0] and a.shape[1] >= FRAME_SHAPE[1]
            how = "INTER_AREA" if shrink else "INTER_LINEAR"
            self.note_once(
                f"resize{how}",
                f"frames of {a.shape[0]}x{a.shape[1]} px resized to {FRAME_SHAPE[0]}x{FRAME_SHAPE[1]} ({how})",
            )
            meta["original_shape"] = (int(a.shape[0]), int(a.shape[1]))
            meta["native_image"] = a = np.ascontiguousarray(a)
            a = cv2.resize(
                a, (FRAME_SHAPE[1], FRAME_SHAPE[0]), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            )
        return np.ascontiguousarray(a), meta

    def binary_mask(self, array: Any) -> np.ndarray:
        """A mask as (H, W) uint8 in {0, 1} at its own size (any non-zero pixel is vein); with a
        :attr:`roi`, a mask of the whole image is cut to it (one already of its size is kept)."""
        m = np.asarray(array)
        while m.ndim > 2 and m.shape[0] == 1:
            m = m[0]
        if m.ndim == 3:
            m = m.max(axis=-1)
        if m.ndim != 2:
            raise SourceError(f"{self.uri}: cannot read a mask of shape {np.asarray(array).shape}")
        if self.roi is not None:
            x0, y0, x1, y1 = self.roi
            if m.shape != (y1 - y0, x1 - x0):
                m = cut_to_roi(self.uri, m, self.roi, "mask")
        if self.mask_label is None and self._labels.several(m):
            self.note_once("labels", f"masks hold labels {self._labels.seen}; all are counted as vein "
                                      "(?mask_label=N takes only the vein's label N)")  # fmt: skip
        return binarize_mask(m, self.mask_label)

    def truth(self, array: Any, meta: dict, binary: bool = False) -> GroundTruth:
        """A frame's ground truth from its mask as read (``binary``: already :meth:`binary_mask`'s);
        the mask at the frame's own size goes into ``meta["native_mask"]`` beside ``native_image``
        (for scoring at the file's size)."""
        native = np.asarray(array) if binary else self.binary_mask(array)
        mask = _frame_sized(native)
        if native.shape != FRAME_SHAPE and "native_image" in meta:
            meta["native_mask"] = native
        return GroundTruth(mask=mask, centroid_px=mask_centroid_px(mask))

    def mask(self, array: Any) -> np.ndarray:
        """Normalise a mask to (70, 70) uint8 in {0, 1} (nearest-neighbour resize)."""
        return _frame_sized(self.binary_mask(array))


def _frame_sized(mask: np.ndarray) -> np.ndarray:
    """A {0, 1} mask at the frame size (nearest-neighbour resize)."""
    if mask.shape == FRAME_SHAPE:
        return mask
    import cv2

    return cv2.resize(mask, (FRAME_SHAPE[1], FRAME_SHAPE[0]), interpolation=cv2.INTER_NEAREST)


def binarize_mask(m: np.ndarray, label: int | None = None) -> np.ndarray:
    """The vein pixels of a mask as uint8 {0, 1}, whatever tool drew it.

    - ``label`` given: the pixels of that value are vein, the rest not (a label map of several
      structures, e.g. 1 vein and 2 artery).
    - Integer and bool masks: every non-zero label is vein (a label map's classes, 0 background),
      except an 8-bit mask whose edges take values between 0 and its top (255, drawn anti-aliased,
      resized or saved as JPEG): there a pixel is vein from half its top.
    - Float masks: a probability map (values within [0, 1]) is vein from 0.5; other floats where
      non-zero. NaN is background.
    """
    m = np.asarray(m)
    if label is not None:
        return (m == label).astype(np.uint8)  # NaN equals no label
    if np.issubdtype(m.dtype, np.floating):
        m = np.nan_to_num(m, nan=0.0, posinf=0.0, neginf=0.0)
        if m.size and m.min() >= 0.0 and m.max() <= 1.0:
            return (m >= 0.5).astype(np.uint8)
        return (m != 0).astype(np.uint8)
    if m.dtype == np.uint8 and m.size:
        top = int(m.max())
        if top >= 128 and ((m > 0) & (m < top)).any():  # soft edges of a 0..255 drawing
            return (m >= (top + 1) // 2).astype(np.uint8)
    return (m != 0).astype(np.uint8)


def label_values(m: np.ndarray) -> list[int]:
    """The non-zero labels of a label map (integer values, at most 255 of them), else ``[]``.

    An 8-bit drawing with soft edges (values up to 255) and a probability map are not label maps.
    """
    m = np.asarray(m)
    if m.dtype == bool or not m.size:
        return []
    if np.issubdtype(m.dtype, np.floating):
        m = m[np.isfinite(m)]
        if not m.size or m.max() <= 1.0 or (m != np.round(m)).any():
            return []
    elif not np.issubdtype(m.dtype, np.integer):
        return []
    values = [int(v) for v in np.unique(m) if v != 0]
    if m.dtype == np.uint8 and values and values[-1] >= 128:
        return []  # a drawing, perhaps anti-aliased (binarize_mask cuts it at half its top)
    return values if len(values) <= 255 else []


class LabelWatch:
    """Notices label-map masks of several structures among a stream's first masks.

    A frame may show one structure only (an artery and no vein), so the labels of the first
    ``frames`` masks are pooled; after that, or once two are seen, it looks no more.
    """

    def __init__(self, frames: int = 32):
        self._left = frames
        self.seen: list[int] = []

    def several(self, mask: np.ndarray) -> bool:
        """Whether this mask makes the labels seen several (true once, at that mask)."""
        if self._left <= 0:
            return False
        self._left -= 1
        self.seen = sorted(set(self.seen) | set(label_values(mask)))[:8]
        if len(self.seen) > 1:
            self._left = 0
            return True
        return False


def check_pixel_spacing(uri: str, spacing: Any) -> tuple[float, float] | None:
    """A ``pixel_spacing_mm`` option as (row_mm, col_mm): one number (square pixels), two, or
    text ``"0.3"`` / ``"0.34,0.2"`` / ``"0.34x0.2"``; ``None`` stays ``None``."""
    if spacing is None:
        return None
    parts: Any = spacing
    if isinstance(spacing, str):
        parts = [p for p in re.split(r"[,x\s]+", spacing.strip()) if p]
    elif not isinstance(spacing, list | tuple | np.ndarray):
        parts = [spacing]
    try:
        values = [float(v) for v in parts]
    except (TypeError, ValueError):
        values = []
    if len(values) == 1:
        values *= 2
    if len(values) != 2 or not all(math.isfinite(v) and 0.0 < v < 100.0 for v in values):
        raise SourceError(
            f"{uri}: pixel_spacing_mm must be one or two sizes in mm (rows, columns), e.g. 0.3 or 0.34,0.2; "
            f"got {spacing!r}"
        )
    return values[0], values[1]


def check_roi(uri: str, roi: Any) -> tuple[int, int, int, int] | None:
    """A ``roi`` option as (x0, y0, x1, y1) pixels, the region ``x0 <= col < x1``, ``y0 <= row < y1``:
    four integers, or text ``"40,60,600,460"``; ``None`` stays ``None``."""
    if roi is None:
        return None
    parts: Any = [p for p in re.split(r"[,\s]+", roi.strip()) if p] if isinstance(roi, str) else roi
    try:
        values = [int(v) for v in parts] if all(float(v) == int(float(v)) for v in parts) else []
    except (TypeError, ValueError):
        values = []
    if len(values) != 4 or min(values) < 0 or values[2] <= values[0] or values[3] <= values[1]:
        raise SourceError(
            f"{uri}: roi must be x0,y0,x1,y1 in pixels with x1 > x0 >= 0 and y1 > y0 >= 0 (the region's left, "
            f"top, right and bottom edges; right and bottom excluded), e.g. roi=40,60,600,460; got {roi!r}"
        )
    x0, y0, x1, y1 = values
    return x0, y0, x1, y1


def cut_to_roi(uri: str, a: np.ndarray, roi: tuple[int, int, int, int], what: str = "image") -> np.ndarray:
    """``a`` (rows, cols[, channels]) cut to ``roi`` (x0, y0, x1, y1, from :func:`check_roi`); an
    image or mask too small to hold it is a :class:`SourceError`."""
    x0, y0, x1, y1 = roi
    h, w = a.shape[:2]
    if x1 > w or y1 > h:
        raise SourceError(
            f"{uri}: roi={x0},{y0},{x1},{y1} (x0,y0,x1,y1 in pixels) lies outside the {what} of "
            f"{w} x {h} px (width x height)"
        )
    return a[y0:y1, x0:x1]


#: Two pixel spacings are said to disagree when one is more than this factor of the other on an axis
#: (the factor within which ``app.segmentation.tiling`` sees a frame whole).
SPACING_DISAGREES_ABOVE = 1.25


def spacing_disagreement(given: Any, own: Any) -> str | None:
    """Why two pixel spacings (rows, cols) mm disagree, or ``None`` when they agree (or either is
    missing or unusable): a spacing given in place of a file's own is then more likely a mistake."""
    try:
        a, b = check_pixel_spacing("given", given), check_pixel_spacing("own", own)
    except SourceError:
        return None
    if a is None or b is None:
        return None
    if all(max(x / y, y / x) <= SPACING_DISAGREES_ABOVE for x, y in zip(a, b, strict=True)):
        return None
    return f"the source says {b[0]:g} x {b[1]:g} mm a pixel, {a[0]:g} x {a[1]:g} mm was given"


def check_mask_label(uri: str, label: Any) -> int | None:
    """A ``mask_label`` option as an int >= 1 (``None`` stays ``None``)."""
    if label is None:
        return None
    try:
        value = int(str(label).strip()) if not isinstance(label, bool) else None
    except ValueError:
        value = None
    if value is None or value < 1 or (isinstance(label, float) and label != value):
        raise SourceError(f"{uri}: mask_label must be a whole number >= 1 (the vein's value in the label map), "
                          f"got {label!r}")  # fmt: skip
    return value


# --------------------------------------------------------------------------------------------
# Base class: state, listeners, iterator and context-manager plumbing
# --------------------------------------------------------------------------------------------


class _RateMeter:
    """Frames per second over a sliding window of recent frame times."""

    def __init__(self, window: int = 30):
        self._times: list[float] = []
        self._window = window

    def tick(self, now: float) -> None:
        self._times.append(now)
        if len(self._times) > self._window:
            del self._times[0]

    def rate(self, now: float) -> float:
        if len(self._times) < 2 or now - self._times[-1] > 2.0:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0


class BaseSource:
    """Plumbing shared by the sources: state, status snapshots, listeners, iteration.

    Subclasses implement ``_open()``, ``_close()`` and ``_read(timeout_s)`` and report
    state changes through ``_set_state``. ``read`` on a closed source raises
    :class:`SourceError`; iteration opens the source if needed and ends when ``read``
    returns ``None``, waiting through :class:`SourceTimeoutError` (a paused replay or a
    reconnecting link) as long as the source is open.
    """

    def __init__(self, uri: str):
        self.uri = uri
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._state = SourceState.CLOSED
        self._message = ""
        self._frames_read = 0
        self._dropped_nonfinite = 0
        self._dropped_damaged = 0
        self._keep_doubtful = False  # deliver doubtful frames flagged instead of dropping them
        self._rate = _RateMeter()
        self._listeners: Listeners[SourceStatus] = Listeners("source")

    # -- subclass hooks ------------------------------------------------------------------
    def _open(self) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    def _read(self, timeout_s: float) -> Frame | None:
        raise NotImplementedError

    # -- state ---------------------------------------------------------------------------
    def _set_state(self, state: SourceState, message: str | None = None) -> None:
        with self._lock:
            changed = state is not self._state or (message is not None and message != self._message)
            self._state = state
            if message is not None:
                self._message = message
            self._cond.notify_all()
        if changed:
            self._notify()

    def _notify(self) -> None:
        if not self._listeners:
            return
        self._listeners.notify(self.status())

    def subscribe(self, listener: StatusListener) -> Callable[[], None]:
        """Call ``listener(status)`` on every state change (from the source's threads).

        Returns a function that unsubscribes it.
        """
        return self._listeners.add(listener)

    def _status_message(self) -> str:
        parts = [self._message] if self._message else []
        if self._dropped_nonfinite:
            what = "delivered blank, flagged doubtful:" if self._keep_doubtful else "dropped"
            parts.append(f"{what} {self._dropped_nonfinite} frame(s) with NaN/inf pixels")
        if self._dropped_damaged:
            what = "flagged" if self._keep_doubtful else "skipped"
            parts.append(f"{what} {self._dropped_damaged} damaged frame(s)")
        return "; ".join(parts)

    def status(self) -> SourceStatus:
        """Snapshot for views and logs; never raises."""
        try:
            with self._lock:
                return SourceStatus(
                    uri=self.uri,
                    state=self._state,
                    frames_read=self._frames_read,
                    fps=self._rate.rate(time.monotonic()),
                    message=self._status_message(),
                )
        except Exception as exc:  # status must never raise
            return SourceStatus(uri=self.uri, state=SourceState.ERROR, message=f"status unavailable: {exc}")

    @property
    def state(self) -> SourceState:
        return self._state

    # -- public API ----------------------------------------------------------------------
    def open(self) -> None:
        """Open the source; a no-op if it is already open.

        Raises
        ------
        SourceError
            If it cannot be opened (missing or corrupt file, absent camera); the state
            becomes ERROR with the reason in ``status().message``.
        """
        with self._lock:
            if self._state is SourceState.ERROR:
                self._safe_close()  # retry from scratch after a failure
            elif self._state is not SourceState.CLOSED:
                return
            self._frames_read = 0
            self._dropped_nonfinite = 0
            self._dropped_damaged = 0
            self._message = ""
        self._set_state(SourceState.CONNECTING)
        try:
            self._open()
        except SourceError as exc:
            self._safe_close()
            self._set_state(SourceState.ERROR, str(exc))
            raise
        except Exception as exc:  # a library failing in an unforeseen way is still a source error
            self._safe_close()
            self._set_state(SourceState.ERROR, f"cannot open: {exc}")
            raise SourceError(f"{self.uri}: cannot open: {type(exc).__name__}: {exc}") from exc

    def _safe_close(self) -> None:
        try:
            self._close()
        except Exception:
            log.exception("%s: error while closing", self.uri)

    def close(self) -> None:
        """Release the source; safe to call twice."""
        with self._lock:
            if self._state is SourceState.CLOSED:
                return
        self._safe_close()
        self._set_state(SourceState.CLOSED, "")

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """Next frame, or ``None`` when a finite source has ended.

        Parameters
        ----------
        timeout_s : float
            Longest wait, in s (>= 0).

        Raises
        ------
        SourceTimeoutError
            If no frame came within ``timeout_s`` but one may come later (paused replay,
            reconnecting or silent link); ``status()`` says which.
        SourceError
            If the source is closed, or a file is corrupt.
        """
        if not (isinstance(timeout_s, int | float) and math.isfinite(timeout_s) and timeout_s >= 0):
            raise SourceError(f"{self.uri}: timeout_s must be a finite number >= 0, got {timeout_s!r}")
        if self._state is SourceState.CLOSED:
            raise SourceError(f"{self.uri}: source is closed; call open() first")
        frame = self._read(float(timeout_s))
        if frame is not None:
            with self._lock:
                self._frames_read += 1
                self._rate.tick(time.monotonic())
        return frame

    def __iter__(self) -> Iterator[Frame]:
        if self._state is SourceState.CLOSED:
            self.open()
        while True:
            try:
                frame = self.read(1.0)
            except SourceTimeoutError:
                if self._state is SourceState.CLOSED:
                    return
                continue
            if frame is None:
                return
            yield frame

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.uri!r}, state={self._state.value})"


# --------------------------------------------------------------------------------------------
# Replay of finite, seekable sources
# --------------------------------------------------------------------------------------------


@dataclass(slots=True)
class RawItem:
    """One frame as a reader stores it, before normalisation."""

    image: np.ndarray | None  # None: a damaged frame the reader could not read; skipped
    timestamp_s: float | None = None  # source clock, reported in Frame.timestamp_s
    mask: np.ndarray | None = None
    media_s: float | None = None  # replay clock when it differs from timestamp_s (recordings)
    index: int | None = None  # Frame.index when it differs from the position in the file
    truth: GroundTruth | None = None  # complete truth, when the file stores it (recordings)
    meta: dict = field(default_factory=dict)


class FrameReader:
    """Random access to the frames of a file; used by :class:`ReplaySource`."""

    #: The file's own frame rate in Hz, when it has one (video fps, npz ``fps``).
    native_fps: float | None = None
    #: ``"rgb"`` or ``"bgr"``: channel order of colour images.
    channel_order: str = "rgb"

    def __len__(self) -> int:
        """Number of frames, when known (a video may only know it once read through)."""
        raise NotImplementedError

    def known_length(self) -> int | None:
        try:
            return len(self)
        except TypeError:
            return None

    def get(self, index: int) -> RawItem | None:
        """Frame ``index``, or ``None`` past the end. Raises SourceError on a corrupt frame."""
        raise NotImplementedError

    def calibrate(self, normalizer: ImageNormalizer) -> None:
        """Let the normaliser see the whole file before the first frame (optional)."""

    def close(self) -> None:
        """Release files."""


class ReplaySource(BaseSource):
    """Replays a file at its own rate or a chosen one, with pause / step / seek / loop.

    Parameters
    ----------
    uri : str
        The file, for status and errors.
    reader_factory : callable
        Opens the file and returns a :class:`FrameReader` (called by ``open``).
    fps : float | None
        Replay rate in Hz; ``None`` = the file's own timing (recorded timestamps, video
        fps, npz ``fps``, else 30 Hz); ``0`` = as fast as the caller reads.
    loop : bool
        Start again at frame 0 after the last frame (timestamps keep increasing).
    paused : bool
        Open paused at frame 0 (``step`` / ``resume`` to go on).
    keep_doubtful : bool
        Deliver a frame with NaN/inf pixels or a damaged file as a blank (black) frame
        flagged ``meta["doubtful"]`` (why), instead of dropping it: tools that need one
        row per frame of the file (``venibot segment``). Off by default, so views and the
        robot never see such a frame.
    mask_label : int, optional
        The vein's value where the file's masks are label maps of several structures
        (``?mask_label=1``); by default every non-zero label is vein.
    envelope_db : float, optional
        The file holds linear envelope amplitudes (a simulator's or beamformer's output before
        log compression): compress them with this dynamic range in dB (``?envelope_db=60``).
    rf : bool
        The file holds RF samples, one scan line a column (``?rf=1``): their envelope is taken
        (``|hilbert|`` along each column), then compressed (``envelope_db``, 60 dB by default).
    pixel_spacing_mm : (row_mm, col_mm) or float, optional
        The frames' pixel size, set as ``meta["pixel_spacing_mm"]`` of every frame in place of
        what the file says (``?pixel_spacing_mm=0.3``): ``venibot segment`` then sees a frame
        of a wider or deeper field than the network's at the network's scale.
    roi : (x0, y0, x1, y1) or str, optional
        Keep only this region of every frame (and of masks drawn on whole frames), in pixels of
        the frame as the file gives it (after a DICOM's own region): ``?roi=40,60,600,460``
        (:class:`ImageNormalizer`).

    Notes
    -----
    Replay never drops frames: a slow reader gets every frame, late. ``Frame.index`` is
    the index in the file; ``Frame.meta["loop"]`` counts completed loops.
    """

    def __init__(
        self,
        uri: str,
        reader_factory: Callable[[], FrameReader],
        fps: float | None = None,
        loop: bool = False,
        paused: bool = False,
        keep_doubtful: bool = False,
        mask_label: int | None = None,
        envelope_db: float | None = None,
        rf: bool = False,
        pixel_spacing_mm: Any = None,
        roi: Any = None,
    ):
        super().__init__(uri)
        self._spacing = check_pixel_spacing(uri, pixel_spacing_mm)
        self._own_spacing_checked: Any = None  # the file's own spacing last checked against it
        self._reader_factory = reader_factory
        self._keep_doubtful = bool(keep_doubtful)
        self._reader: FrameReader | None = None
        self._fps = self._check_fps(fps)
        self._loop = bool(loop)
        self._start_paused = bool(paused)
        self._normalizer = ImageNormalizer(
            uri, mask_label=check_mask_label(uri, mask_label), envelope_db=envelope_db, rf=rf, roi=roi
        )
        self._next = 0
        self._steps = 0
        self._playing = True
        self._ended = False
        self._loops = 0
        self._loop_offset_s = 0.0
        self._last_ts: float | None = None
        self._anchor: tuple[float, float] | None = None  # (wall_s, media_s) pairing the two clocks
        self._pending: tuple[int, RawItem | None] | None = None  # item loaded but not yet due

    def _check_fps(self, fps: float | None) -> float | None:
        if fps is None:
            return None
        if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) or fps < 0:
            raise SourceError(f"{self.uri}: fps must be a number >= 0 (0 = as fast as possible), got {fps!r}")
        return float(fps)

    # -- hooks ---------------------------------------------------------------------------
    def _open(self) -> None:
        self._reader = self._reader_factory()
        self._normalizer.channel_order = self._reader.channel_order
        self._reader.calibrate(self._normalizer)
        self._next = 0
        self._steps = 0
        self._loops = 0
        self._loop_offset_s = 0.0
        self._last_ts = None
        self._ended = False
        self._playing = not self._start_paused
        self._anchor = None
        self._pending = None
        self._set_state(SourceState.STREAMING if self._playing else SourceState.PAUSED, self._describe())

    def _describe(self) -> str:
        n = self._reader.known_length() if self._reader is not None else None
        if self._fps == 0:
            rate = "as fast as possible"
        elif self._fps is None:
            rate = f"the file's own timing ({self._file_fps():g} fps when it has none)"
        else:
            rate = f"{self._fps:g} fps"
        return f"{'?' if n is None else n} frames, replay at {rate}{', looping' if self._loop else ''}"

    def _close(self) -> None:
        # under the lock: a reader thread may be decoding a frame from this very file
        with self._lock:
            if self._reader is not None:
                self._reader.close()
                self._reader = None
            self._cond.notify_all()

    def _file_fps(self) -> float:
        """The file's own rate (timestamps of files without timing are index / this)."""
        native = self._reader.native_fps if self._reader is not None else None
        return native if native and math.isfinite(native) and native > 0 else DEFAULT_FPS

    def _effective_fps(self) -> float:
        """The replay rate (0 = unpaced)."""
        return self._fps if self._fps is not None else self._file_fps()

    def _media_time(self, index: int, item: RawItem | None) -> float:
        """Where frame ``index`` sits on the replay clock, in s."""
        if self._fps is None and item is not None:
            if item.media_s is not None:
                return float(item.media_s)
            if item.timestamp_s is not None:
                return float(item.timestamp_s)
        return index / self._effective_fps()

    # -- controls ------------------------------------------------------------------------
    @property
    def position(self) -> int:
        """Index of the frame the next ``read`` returns."""
        return self._next

    @property
    def length(self) -> int | None:
        """Number of frames, when known."""
        return self._reader.known_length() if self._reader is not None else None

    @property
    def fps(self) -> float | None:
        """Chosen replay rate (``None`` = the file's own, 0 = as fast as possible)."""
        return self._fps

    def set_fps(self, fps: float | None) -> None:
        """Change the replay rate; takes effect from the next frame."""
        with self._lock:
            self._fps = self._check_fps(fps)
            self._anchor = None
            self._cond.notify_all()

    def pause(self) -> None:
        """Stop delivering frames; ``read`` then waits for ``step`` / ``resume``."""
        with self._lock:
            self._require_open()
            self._playing = False
            self._steps = 0
        self._set_state(self._derived_state())

    def resume(self) -> None:
        """Continue at the replay rate from the current position."""
        with self._lock:
            self._require_open()
            self._playing = True
            self._steps = 0
            self._anchor = None
        self._set_state(self._derived_state())

    def step(self, n: int = 1) -> None:
        """Pause (if playing) and let the next ``n`` reads each return one frame at once."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise SourceError(f"{self.uri}: step count must be an integer >= 1, got {n!r}")
        with self._lock:
            self._require_open()
            self._playing = False
            self._steps += n
        self._set_state(self._derived_state())

    def seek(self, index: int) -> None:
        """Make frame ``index`` (0-based) the next one read.

        Raises
        ------
        SourceError
            If ``index`` is negative or past the last frame.
        """
        with self._lock:
            self._require_open()
            n = self.length
            if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
                raise SourceError(f"{self.uri}: seek index must be an integer >= 0, got {index!r}")
            if n is not None and index >= n:
                raise SourceError(f"{self.uri}: seek index {index} is past the last frame {n - 1}")
            self._next = int(index)
            self._ended = False
            self._anchor = None
            self._last_ts = None  # after a seek the timestamps are the file's, even backwards
        self._set_state(self._derived_state())

    def _require_open(self) -> None:
        if self._state is SourceState.CLOSED or self._reader is None:
            raise SourceError(f"{self.uri}: source is closed; call open() first")

    def _derived_state(self) -> SourceState:
        if self._reader is None:
            return SourceState.CLOSED
        if self._ended:
            return SourceState.ENDED
        return SourceState.STREAMING if self._playing else SourceState.PAUSED

    # -- reading -------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> Frame | None:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                if self._reader is None:
                    raise SourceError(f"{self.uri}: source is closed")
                if self._ended:
                    return None
                stepping = not self._playing and self._steps > 0
                if not self._playing and not stepping:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        raise SourceTimeoutError(
                            f"{self.uri}: paused at frame {self._next}; call resume() or step() to go on"
                        )
                    self._cond.wait(remaining)
                    continue
                index = self._next
                if self._pending is not None and self._pending[0] == index:
                    item = self._pending[1]
                else:
                    try:
                        item = self._reader.get(index)
                    except SourceError as exc:
                        self._set_state(SourceState.ERROR, str(exc))
                        raise
                    self._pending = (index, item)
                if item is None:
                    self._pending = None
                    if self._loop and index > 0:
                        self._loops += 1
                        period = 1.0 / self._file_fps()
                        self._loop_offset_s = (self._last_ts or 0.0) + period - self._first_ts()
                        self._next = 0
                        self._anchor = None
                        continue
                    self._ended = True
                    self._set_state(SourceState.ENDED, self._describe())
                    return None
                if self._playing and self._fps != 0:
                    media_s = self._media_time(index, item)
                    now = time.monotonic()
                    if self._anchor is None:
                        self._anchor = (now, media_s)
                    due = self._anchor[0] + (media_s - self._anchor[1])
                    if due > now:
                        if now >= deadline:
                            raise SourceTimeoutError(
                                f"{self.uri}: frame {index} is due in {due - now:.3f} s, after the {timeout_s:g} s timeout"
                            )
                        # woken early by pause / seek / set_fps / close: everything is decided again
                        self._cond.wait(min(due, deadline) - now)
                        continue
                self._pending = None
                doubtful = None
                then = "delivered blank, flagged doubtful" if self._keep_doubtful else "skipped"
                if item.image is None:
                    self._dropped_damaged += 1
                    doubtful = f"damaged frame ({item.meta.get('damaged', '')})"
                    log.warning("%s: frame %d is damaged; %s (%s)", self.uri, index, then, item.meta.get("damaged", ""))
                else:
                    try:
                        image, notes = self._normalizer(item.image)
                    except NonFiniteFrameError:
                        self._dropped_nonfinite += 1
                        doubtful = "NaN/inf pixels"
                        if self._dropped_nonfinite == 1:
                            log.warning("%s: frame %d has NaN/inf pixels; %s (doubtful data)", self.uri, index, then)
                    except SourceError as exc:
                        self._set_state(SourceState.ERROR, str(exc))
                        raise SourceError(f"{self.uri}: frame {index}: {exc}") from None
                self._next = index + 1
                if doubtful is not None:
                    if not self._keep_doubtful:
                        continue
                    image, notes = np.zeros(FRAME_SHAPE, np.uint8), {"doubtful": doubtful}
                if stepping:
                    self._steps -= 1
                truth = item.truth
                if truth is None and item.mask is not None:
                    truth = self._normalizer.truth(item.mask, notes)
                ts = (item.timestamp_s if item.timestamp_s is not None else index / self._file_fps()) + (
                    self._loop_offset_s
                )
                if self._last_ts is not None and ts < self._last_ts:
                    ts = self._last_ts  # keep the source clock monotonic whatever the file says
                self._last_ts = ts
                meta = {**item.meta, **notes}
                if "crop_px" in item.meta and "crop_px" in notes:  # a roi inside a DICOM's own region
                    (fx, fy), (rx, ry) = item.meta["crop_px"], notes["crop_px"]
                    meta["crop_px"], meta["uncropped_shape"] = (fx + rx, fy + ry), item.meta["uncropped_shape"]
                if self._spacing is not None:
                    own = meta.get("pixel_spacing_mm")
                    if own is not None:
                        meta["file_pixel_spacing_mm"] = own
                        key = tuple(np.ravel(own).tolist())
                        why = None if key == self._own_spacing_checked else spacing_disagreement(self._spacing, own)
                        self._own_spacing_checked = key  # a file's spacing rarely changes: checked once
                        if why:
                            self._normalizer.note_once(
                                "spacing", f"{why} (?pixel_spacing_mm=): the option is used; check it"
                            )
                    meta["pixel_spacing_mm"] = self._spacing
                if self._loops:
                    meta["loop"] = self._loops
                frame_index = index if item.index is None else int(item.index)
                return Frame(image=image, timestamp_s=float(ts), index=frame_index, truth=truth, meta=meta)

    def _first_ts(self) -> float:
        first = self._reader.get(0) if self._reader is not None else None
        if first is not None and first.timestamp_s is not None:
            return float(first.timestamp_s)
        return 0.0


# --------------------------------------------------------------------------------------------
# File readers
# --------------------------------------------------------------------------------------------


def _truncated_error(path: Path, exc: BaseException) -> SourceError:
    return SourceError(
        f"{path}: cannot read the file ({type(exc).__name__}: {exc}); it may be truncated or not what "
        "its name says — re-export or re-copy it"
    )


def load_npz(path: Path, mmap: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read the arrays of an ``.npz``, memory-mapping the members named in ``mmap``.

    ``np.load`` reads an npz member whole; a 100,000-frame dataset would then take its
    full size in memory before the first frame. Members stored uncompressed (``np.savez``)
    are memory-mapped instead; compressed ones (``np.savez_compressed``) are read whole.
    Object arrays are refused (no pickles).
    """
    arrays: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(path) as zf, open(path, "rb") as raw:
        for info in zf.infolist():
            if not info.filename.endswith(".npy"):
                continue
            name = info.filename[:-4]
            if name in mmap and info.compress_type == zipfile.ZIP_STORED and not info.flag_bits & 0x1:
                # the member's bytes start after its local header (30 bytes + name + extra)
                raw.seek(info.header_offset)
                local = raw.read(30)
                if len(local) < 30 or local[:4] != b"PK\x03\x04":
                    raise zipfile.BadZipFile(f"member {info.filename}: bad local header")
                name_len, extra_len = struct.unpack("<HH", local[26:30])
                raw.seek(info.header_offset + 30 + name_len + extra_len)
                version = np.lib.format.read_magic(raw)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(raw)
                else:
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(raw)
                if dtype.hasobject:
                    raise ValueError(f"member {name} holds Python objects; refused (no pickles)")
                offset = raw.tell()
                needed = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
                if offset + needed > info.header_offset + 30 + name_len + extra_len + info.file_size or needed == 0:
                    if needed == 0:
                        arrays[name] = np.zeros(shape, dtype)
                        continue
                    raise EOFError(f"member {name} is shorter than its header says")
                arrays[name] = np.memmap(
                    path, dtype=dtype, mode="r", offset=offset, shape=shape, order="F" if fortran else "C"
                )
            else:
                with zf.open(info) as member:
                    arrays[name] = np.lib.format.read_array(member, allow_pickle=False)
    return arrays


def _npy_masks_beside(path: Path) -> dict[str, np.ndarray]:
    """The masks of the frames in ``path`` (an ``.npy``) kept in a file beside it, as ``{key: array}``.

    ``NAME_mask.npy`` (or another of :data:`MASK_SUFFIXES`) is the masks, checked against the frames;
    beside frames named as :data:`FRAME_KEYS` (``images.npy``, ``X.npy``), ``masks.npy`` or another
    name of :data:`MASK_KEYS` (``labels.npy``, ``y.npy``) is taken when its shape is the frames'.
    """
    stem = path.stem
    named = [(f"{stem}{end}.npy", "masks") for end in MASK_SUFFIXES]
    if stem.lower() in FRAME_KEYS:
        named += [(f"{variant}.npy", key) for key in MASK_KEYS for variant in dict.fromkeys((key, key.upper()))]
    for name, key in named:
        candidate = path.with_name(name)
        if candidate.is_file() and candidate != path:
            log.info("%s: masks from %s", path, name)
            return {key: np.load(candidate, mmap_mode="r", allow_pickle=False)}
    return {}


class NpzReader(FrameReader):
    """An ``.npz`` with ``frames`` (N, H, W[, C]) and optional ``masks``, ``timestamps_s``, ``fps``.

    Files from other tools are read too: the frames may be named as in :data:`FRAME_KEYS`
    (``images``, ``arr_0``, ...) or be the file's only image stack (logged), the masks
    ``mask`` or a name of :data:`MASK_KEYS` (``labels``, ``gt``, ``y``, ...) of the frames'
    shape; an ``.npy`` holds the frames alone (one frame if 2-D), its masks in a file beside it
    (:func:`_npy_masks_beside`: ``NAME_mask.npy``, or ``masks.npy`` / ``y.npy`` beside ``images.npy`` /
    ``X.npy``). Several candidate stacks and
    no ``frames`` is refused rather than guessed. An (H, W, 3|4) array is one colour image.
    Masks are binarised by :func:`binarize_mask`.

    Files written by ``venibot dataset simulate`` also carry ``volunteer`` (N,),
    ``condition`` (N,) and ``labeled`` (N,) bool: they go into ``Frame.meta``, and frames not
    labelled get no ground truth.
    """

    def __init__(self, path: Path, arrays: Mapping[str, np.ndarray] | None = None):
        """``arrays``: the file's arrays already read (frame axis first), for other containers."""
        self.path = path
        data = dict(arrays) if arrays is not None else self._load(path)
        frames_key = self._frames_key(data)
        self.frames = self._one_colour_image(data[frames_key])
        self.masks = self._masks(data, frames_key)
        timestamps = data.get("timestamps_s")
        fps = data.get("fps")
        self.volunteer = data.get("volunteer")
        self.labeled = data.get("labeled")
        self.condition = data.get("condition")  # dataset tool: imaging condition code per frame
        n = self._check_frames()
        self.timestamps_s = self._check_timestamps(timestamps, n)
        self.native_fps = self._check_fps(fps)
        for name in ("volunteer", "labeled", "condition"):
            arr = getattr(self, name)
            if arr is not None and arr.shape != (n,):
                raise SourceError(f"{path}: '{name}' has shape {arr.shape}, expected ({n},)")

    @staticmethod
    def _load(path: Path) -> dict[str, np.ndarray]:
        try:
            if path.suffix.lower() == ".npy":
                frames = np.load(path, mmap_mode="r", allow_pickle=False)
                return {"frames": frames[np.newaxis] if frames.ndim == 2 else frames, **_npy_masks_beside(path)}
            return load_npz(path, mmap=(*MASK_KEYS, *FRAME_KEYS))
        except SourceError:
            raise
        except FileNotFoundError:
            raise SourceError(f"{path}: no such file") from None
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, struct.error) as exc:
            raise _truncated_error(path, exc) from None

    def _one_colour_image(self, frames: Any) -> Any:
        """An (H, W, 3|4) array is one colour image, not H frames three pixels wide (logged)."""
        shape = tuple(frames.shape)
        if len(shape) != 3 or shape[-1] not in (3, 4) or min(shape[:2]) < 8:
            return frames
        log.info("%s: frames %s read as one colour image (H, W, %d)", self.path, shape, shape[-1])
        whole = frames if isinstance(frames, np.ndarray) else np.stack([frames[i] for i in range(shape[0])])
        return np.ascontiguousarray(whole)[np.newaxis]

    def _masks(self, data: Mapping[str, np.ndarray], frames_key: str) -> np.ndarray | None:
        """``masks`` or ``mask`` (checked against the frames later), else another name of
        :data:`MASK_KEYS` whose array is (N, H, W) like the frames (logged)."""
        shape = tuple(self.frames.shape[:3])
        for key in MASK_KEYS:
            a = data.get(key)
            if a is None or key == frames_key:
                continue
            if shape[0] == 1 and a.ndim == 2:
                a = a[np.newaxis]  # one image's mask
            if key in ("masks", "mask"):
                return a
            if tuple(a.shape[:3]) == shape and a.ndim in (3, 4):
                log.info("%s: masks read from %r", self.path, key)
                return a
        return None

    def _frames_key(self, data: Mapping[str, np.ndarray]) -> str:
        """``frames``, else the first of :data:`FRAME_KEYS` present, else the only image stack."""
        key = next((k for k in FRAME_KEYS if k in data), None)
        if key is None:
            stacks = [k for k, a in data.items() if a.ndim in (3, 4) and k not in MASK_KEYS]
            if len(stacks) != 1:
                raise SourceError(
                    f"{self.path}: no 'frames' array (found {sorted(data)}); expected frames (N, H, W)"
                    + (f"; several could be frames ({', '.join(sorted(stacks))}): name one 'frames'" if stacks else "")
                )
            key = stacks[0]
        if key != "frames":
            log.warning("%s: no 'frames' array; reading frames from %r %s", self.path, key, tuple(data[key].shape))
        return key

    def _check_frames(self) -> int:
        f = self.frames
        if f.ndim not in (3, 4) or f.shape[0] == 0 or (f.ndim == 4 and f.shape[-1] not in (1, 3, 4)):
            raise SourceError(
                f"{self.path}: 'frames' has shape {f.shape}; expected (N, H, W) or (N, H, W, 3) with N >= 1"
            )
        if f.dtype == object or not (np.issubdtype(f.dtype, np.number) or f.dtype == np.bool_):
            raise SourceError(f"{self.path}: 'frames' has type {f.dtype}; expected a numeric image type")
        if self.masks is not None and self.masks.shape[:3] != f.shape[:3]:
            raise SourceError(
                f"{self.path}: 'masks' has shape {self.masks.shape}, frames {f.shape}; they must match (N, H, W)"
            )
        return int(f.shape[0])

    def _check_timestamps(self, ts: np.ndarray | None, n: int) -> np.ndarray | None:
        if ts is None:
            return None
        ts = np.asarray(ts, dtype=np.float64)
        if ts.shape != (n,) or not np.isfinite(ts).all() or (np.diff(ts) < 0).any():
            raise SourceError(
                f"{self.path}: 'timestamps_s' must be {n} finite, non-decreasing seconds; got shape {ts.shape}"
            )
        return ts

    def _check_fps(self, fps: np.ndarray | None) -> float | None:
        if fps is None:
            return None
        try:
            value = float(np.asarray(fps).reshape(()))
        except (TypeError, ValueError):
            raise SourceError(f"{self.path}: 'fps' must be one number, got shape {np.shape(fps)}") from None
        if not (math.isfinite(value) and value > 0):
            raise SourceError(f"{self.path}: 'fps' must be > 0, got {value}")
        return value

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def calibrate(self, normalizer: ImageNormalizer) -> None:
        normalizer.calibrate(self.frames)

    def get(self, index: int) -> RawItem | None:
        if index >= len(self):
            return None
        meta: dict = {}
        if self.volunteer is not None:
            meta["volunteer"] = int(self.volunteer[index])
        if self.condition is not None:
            meta["condition"] = int(self.condition[index])
        mask = None
        if self.masks is not None and (self.labeled is None or bool(self.labeled[index])):
            mask = self.masks[index]
        ts = None if self.timestamps_s is None else float(self.timestamps_s[index])
        return RawItem(image=self.frames[index], timestamp_s=ts, mask=mask, meta=meta)


class VideoReader(FrameReader):
    """A video file decoded by OpenCV; seekable through ``CAP_PROP_POS_FRAMES``."""

    channel_order = "bgr"

    def __init__(self, path: Path):
        import cv2

        self._cv2 = cv2
        self.path = path
        if not path.is_file():
            raise SourceError(f"{path}: no such file")
        self._cap = cv2.VideoCapture(str(path))
        if not self._cap.isOpened():
            self._cap.release()
            raise SourceError(f"{path}: OpenCV cannot open this video (corrupt, or a codec it lacks)")
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.native_fps = float(fps) if math.isfinite(fps) and 0 < fps < 10_000 else None
        count = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
        self._announced = int(count) if math.isfinite(count) and count > 0 else None
        self._length: int | None = None
        self._pos = 0
        if self.get(0) is None:
            self.close()
            raise SourceError(f"{path}: the video holds no decodable frame (empty or truncated)")

    def __len__(self) -> int:
        if self._length is None:
            raise TypeError("video length is not known until the last frame is read")
        return self._length

    def get(self, index: int) -> RawItem | None:
        if self._length is not None and index >= self._length:
            return None
        if index != self._pos:
            self._cap.set(self._cv2.CAP_PROP_POS_FRAMES, index)
        ok, image = self._cap.read()
        if not ok or image is None:
            self._length = index
            if self._announced and index < self._announced:
                log.warning(
                    "%s: video ended at frame %d of %d announced (truncated file?)", self.path, index, self._announced
                )
            self._pos = index
            return None
        self._pos = index + 1
        fps = self.native_fps or DEFAULT_FPS
        return RawItem(image=image, timestamp_s=index / fps)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


#: Folder names that hold masks, not frames (``ROOT/images/x.png`` + ``ROOT/masks/x.png``).
MASK_DIRS = frozenset(
    {"masks", "mask", "labels", "label", "gt", "ground_truth", "groundtruth", "annotations", "segmentations"}
)
#: Folder names that hold the frames beside a mask folder; not taken for volunteer names.
IMAGE_DIRS = frozenset({"images", "image", "imgs", "frames"})


def _other_sources_in(folder: Path, limit: int = 3) -> list[str]:
    """Names of up to ``limit`` files in ``folder`` that open as sources themselves (DICOM, .mat, ...)."""
    from app.imaging.dicom import DICOM_EXTENSIONS, is_dicom
    from app.imaging.hdf5 import HDF5_EXTENSIONS

    kinds = (".npz", ".npy", ".mat", *SEQUENCE_EXTENSIONS, *NIFTI_SUFFIXES, *HDF5_EXTENSIONS, *DICOM_EXTENSIONS,
             *VIDEO_EXTENSIONS)  # fmt: skip
    found = []
    for p in sorted(folder.iterdir(), key=lambda q: natural_key(q.name)):
        if p.is_file() and (split_name(p)[1].lower() in kinds or (not p.suffix and is_dicom(p))):
            found.append(p.name)
            if len(found) == limit:
                break
    return found


#: Name endings of a frame's mask beside it (``a.png`` and ``a_mask.png``); ``_mask`` is the
#: project's own, the others are taken when the frame they name is there too.
#: ``-label`` is 3D Slicer's name for a label map.
MASK_SUFFIXES = ("_mask", "_label", "_labels", "_gt", "_seg", "_segmentation", "_annotation", "_truth", "_vein",
                 "_vessel", "-label")  # fmt: skip


def split_name(p: Path) -> tuple[str, str]:
    """``p``'s name as (stem, suffix), with a NIfTI ``.nii.gz`` one suffix."""
    if p.name.lower().endswith(".nii.gz"):
        return p.name[: -len(".nii.gz")], p.name[-len(".nii.gz") :]
    return p.stem, p.suffix


def is_nifti_name(p: Path) -> bool:
    """Whether ``p``'s name ends as a NIfTI file's does (:data:`NIFTI_SUFFIXES`)."""
    return p.name.lower().endswith(NIFTI_SUFFIXES)


def mask_base(p: Path) -> str | None:
    """The frame name mask file ``p`` belongs to (``a`` for ``a_mask.png``, or for ``a_gt.png``
    beside ``a.png``: the other :data:`MASK_SUFFIXES` count only beside their frame), else None."""
    stem, suffix = split_name(p)
    if stem.endswith("_mask"):
        return stem[: -len("_mask")]
    for end in MASK_SUFFIXES[1:]:
        if stem.lower().endswith(end) and len(stem) > len(end):
            base = stem[: -len(end)]
            if any(p.with_name(base + ext).is_file() for ext in (suffix, *sorted(IMAGE_EXTENSIONS))):
                return base
    return None


def is_mask_name(p: Path) -> bool:
    """``p`` is a mask by its name (see :func:`mask_base`)."""
    return mask_base(p) is not None


def _iter_folder_images(path: Path) -> Iterator[Path]:
    return (
        p
        for p in path.rglob("*")
        if p.is_file()
        and p.suffix.lower() in IMAGE_EXTENSIONS
        and not MASK_DIRS.intersection(part.lower() for part in p.relative_to(path).parts[:-1])
        and not is_mask_name(p)
    )


def folder_images(path: Path) -> list[Path]:
    """The frame images under folder ``path`` (not masks, not mask folders), in natural order."""
    return sorted(_iter_folder_images(path), key=lambda p: natural_key(str(p.relative_to(path))))


class FolderReader(FrameReader):
    """A folder of image files, read recursively in natural order.

    A frame's mask is ``NAME_mask.EXT`` (or ``NAME_mask.png``; also ``_label``, ``_gt``, ``_seg``
    and the other :data:`MASK_SUFFIXES`) beside ``NAME.EXT``, the layout
    of ``venibot dataset`` real-data folders (``VOLUNTEER/NAME.png``), or the file of the same
    relative path and name (any image type) in a mask folder (:data:`MASK_DIRS`) inside the
    folder, or beside it when the folder is an image folder (:data:`IMAGE_DIRS`):
    ``ROOT/images/a.png`` with ``ROOT/masks/a.png``, given ``ROOT`` or ``ROOT/images``.
    Mask folders are never read as frames.

    A multi-page TIFF (an ImageJ or simulator stack) gives one frame per page, in page
    order; its mask, when it has one, is a TIFF with the same number of pages.
    """

    channel_order = "bgr"

    def __init__(self, path: Path, fps: float | None = None):
        import cv2

        self._cv2 = cv2
        self.path = path
        self._listings: dict[Path, set[str]] = {}
        if path.is_file():
            self.files = [path]
            root = path.parent
        else:
            root = path
            self.files = folder_images(path)
        if not self.files:
            others = _other_sources_in(path) if path.is_dir() else []
            raise SourceError(
                f"{path}: no image files ({', '.join(sorted(IMAGE_EXTENSIONS))}) in this folder or below it"
                + (f"; it holds files that are sources of their own ({', '.join(others)}): open one of them as the source"
                   if others else "")
            )  # fmt: skip
        # (file, page): a multi-page TIFF contributes one entry per page
        self._page_counts: dict[Path, int] = {f: self._page_count(f) for f in self.files}
        self._chunks: dict[Path, tuple[int, list[np.ndarray]]] = {}  # TIFF stack -> (first page, pages)
        self._chunk_pages: dict[Path, int] = {}
        self.pages = [(f, page) for f in self.files for page in range(self._page_counts[f])]
        if len(self.pages) > len(self.files):
            log.info("%s: %d frames from %d files (multi-page TIFF stacks)", path, len(self.pages), len(self.files))
        self.root = root
        beside = [root.parent] if root.name.lower() in IMAGE_DIRS else []
        self.mask_roots = [d for base in (root, *beside) if base.is_dir() for d in sorted(base.iterdir())
                           if d.is_dir() and d.name.lower() in MASK_DIRS]  # fmt: skip
        if self.mask_roots:
            log.info("%s: masks from %s", path, ", ".join(str(d) for d in self.mask_roots))

    def __len__(self) -> int:
        return len(self.pages)

    def _page_count(self, path: Path) -> int:
        """Pages of a TIFF (1 for other files, and for a TIFF too damaged to count: read errors later)."""
        if path.suffix.lower() not in (".tif", ".tiff"):
            return 1
        try:
            return max(1, int(self._cv2.imcount(str(path))))
        except self._cv2.error:
            return 1

    def _imread(self, path: Path, page: int = 0) -> np.ndarray:
        if self._page_counts.get(path, 1) == 1:
            image = self._cv2.imread(str(path), self._cv2.IMREAD_UNCHANGED)
        else:
            image = self._stack_page(path, page)
        if image is None:
            where = f" (page {page + 1})" if page else ""
            raise SourceError(f"{path}{where}: cannot decode this image file (corrupt or unsupported format)")
        return image

    def _stack_page(self, path: Path, page: int) -> np.ndarray | None:
        """One page of a TIFF stack, read in chunks: each read walks the stack's directory
        from its first page, so page-by-page reading of a long stack would be quadratic."""
        cached = self._chunks.get(path)
        if cached is None or not cached[0] <= page < cached[0] + len(cached[1]):
            count = self._chunk_pages.get(path, 1)
            ok, images = self._cv2.imreadmulti(str(path), start=page, count=count, flags=self._cv2.IMREAD_UNCHANGED)
            if not ok or not images:
                return None
            # chunks of about STACK_CHUNK_BYTES once the page size is known
            self._chunk_pages[path] = int(np.clip(STACK_CHUNK_BYTES // max(1, images[0].nbytes), 1, 8192))
            self._chunks.pop(path, None)
            while len(self._chunks) >= 2:  # a stack and its mask stack are held, no more
                self._chunks.pop(next(iter(self._chunks)))
            cached = self._chunks[path] = (page, images)
        return cached[1][page - cached[0]]

    def _listed(self, candidate: Path) -> bool:
        """Whether ``candidate`` is in its folder's listing (read once a folder, not a stat a name)."""
        folder = candidate.parent
        names = self._listings.get(folder)
        if names is None:
            try:
                names = self._listings[folder] = set(os.listdir(folder))
            except OSError:
                names = self._listings[folder] = set()
        return candidate.name in names and candidate.is_file()

    def _mask_file(self, path: Path, rel: Path) -> Path | None:
        suffixes = (path.suffix, ".png", *sorted(IMAGE_EXTENSIONS))
        for end in MASK_SUFFIXES:  # beside the frame: a_mask.png, a_label.png, a_gt.png, ...
            for suffix in suffixes:
                candidate = path.with_name(f"{path.stem}{end}{suffix}")
                if self._listed(candidate):
                    return candidate
        # ROOT/images/a/b.png -> MASKS/a/b.* (or MASKS/a/b_mask.*), and ROOT/a/b.png -> MASKS/a/b.*
        tails = [rel] + ([Path(*rel.parts[1:])] if len(rel.parts) > 1 else [])
        for mask_root in self.mask_roots:
            for tail in tails:
                stem = mask_root / tail.parent / tail.stem
                for end in ("", *MASK_SUFFIXES):
                    for suffix in suffixes:
                        candidate = stem.with_name(stem.name + end + suffix)
                        if self._listed(candidate):
                            return candidate
        return None

    def get(self, index: int) -> RawItem | None:
        if index >= len(self.pages):
            return None
        path, page = self.pages[index]
        image = self._imread(path, page)
        rel = path.relative_to(self.root)
        mask_file = self._mask_file(path, rel)
        mask = None
        pages = self._page_counts[path]
        if mask_file is not None:
            if pages > 1:
                mask_pages = self._page_counts.setdefault(mask_file, self._page_count(mask_file))
                if mask_pages != pages:
                    raise SourceError(
                        f"{mask_file}: the mask has {mask_pages} page(s) and its image {rel} {pages}; "
                        "a stack's mask needs one page per frame"
                    )
            mask = self._imread(mask_file, page)
        meta: dict = {"file": str(rel)}
        if pages > 1:
            meta["page"] = page
        folders = [part for part in rel.parts[:-1] if part.lower() not in IMAGE_DIRS]
        if folders:
            meta["volunteer"] = folders[0]
        return RawItem(image=image, mask=mask, meta=meta)


class NpzSource(ReplaySource):
    """Replay of an ``.npz`` file (see :class:`NpzReader`)."""

    def __init__(self, path: str | Path, **options: Any):
        """``options``: :class:`ReplaySource`'s (``fps``, ``loop``, ``paused``, ``keep_doubtful``)."""
        path = Path(path)
        super().__init__(str(path), lambda: NpzReader(path), **options)


class VideoSource(ReplaySource):
    """Replay of a video file at its own fps (see :class:`VideoReader`)."""

    def __init__(self, path: str | Path, **options: Any):
        """``options``: :class:`ReplaySource`'s (``fps``, ``loop``, ``paused``, ``keep_doubtful``)."""
        path = Path(path)
        super().__init__(str(path), lambda: VideoReader(path), **options)


class FolderSource(ReplaySource):
    """Replay of a folder of images (see :class:`FolderReader`), at 30 fps unless told."""

    def __init__(self, path: str | Path, **options: Any):
        """``options``: :class:`ReplaySource`'s (``fps``, ``loop``, ``paused``, ``keep_doubtful``)."""
        path = Path(path)
        super().__init__(str(path), lambda: FolderReader(path), **options)


# --------------------------------------------------------------------------------------------
# Camera / frame grabber
# --------------------------------------------------------------------------------------------


class CameraSource(BaseSource):
    """A camera or frame grabber through OpenCV ``VideoCapture(index)``.

    A grabber thread reads the device so that ``read(timeout_s)`` never blocks longer than
    its timeout, even when the driver stalls. When the device stops delivering, the state
    becomes CONNECTING and the device is reopened with exponential backoff.

    Parameters
    ----------
    index : int
        Device number (``camera:0`` = 0).
    open_timeout_s : float
        Longest wait for the device to open, in s.
    max_backoff_s : float
        Longest pause between two reopen attempts, in s.
    capture_factory : callable, optional
        Returns an object with the ``VideoCapture`` methods (``isOpened``, ``read``,
        ``release``); tests pass a video file here. Default ``cv2.VideoCapture(index)``.
    roi : (x0, y0, x1, y1) or str, optional
        Keep only this region of the picture (``camera:0?roi=40,60,600,460``): a grabber of a
        scanner's video output sees its whole screen (:class:`ImageNormalizer`).
    """

    def __init__(
        self,
        index: int,
        open_timeout_s: float = 5.0,
        max_backoff_s: float = 5.0,
        capture_factory: Callable[[], Any] | None = None,
        roi: Any = None,
    ):
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise SourceError(f"camera:{index}: the camera number must be an integer >= 0")
        super().__init__(f"camera:{index}")
        self.index = index
        self.open_timeout_s = float(open_timeout_s)
        self.max_backoff_s = float(max_backoff_s)
        self._factory = capture_factory
        self._normalizer = ImageNormalizer(self.uri, channel_order="bgr", roi=roi)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._latest: Frame | None = None
        self._count = 0
        self._failures = 0

    def _make_capture(self) -> Any:
        if self._factory is not None:
            return self._factory()
        import cv2

        # OpenCV prints a backend warning per failed probe; our SourceError says it better.
        log_api = getattr(getattr(cv2, "utils", None), "logging", None)
        previous = log_api.getLogLevel() if log_api is not None else None
        if log_api is not None:
            log_api.setLogLevel(log_api.LOG_LEVEL_ERROR)
        try:
            return cv2.VideoCapture(self.index)
        finally:
            if log_api is not None:
                log_api.setLogLevel(previous)

    def _open_capture(self, timeout_s: float) -> Any:
        """Open the device in a helper thread, so that a hanging driver cannot hang us."""
        box: dict[str, Any] = {}

        def target() -> None:
            try:
                box["cap"] = self._make_capture()
            except Exception as exc:
                box["error"] = exc

        t = threading.Thread(target=target, name=f"{self.uri}-open", daemon=True)
        t.start()
        t.join(timeout_s)
        if t.is_alive():
            raise SourceError(f"{self.uri}: the device did not open within {timeout_s:g} s; is it in use or absent?")
        if "error" in box:
            raise SourceError(f"{self.uri}: cannot open the device: {box['error']}")
        cap = box["cap"]
        if not cap.isOpened():
            cap.release()
            raise SourceError(
                f"{self.uri}: no camera or frame grabber number {self.index} (OpenCV cannot open it); "
                "check the cable and the device number"
            )
        return cap

    def _open(self) -> None:
        cap = self._open_capture(self.open_timeout_s)
        self._stop.clear()
        self._latest = None
        self._count = 0
        self._set_state(SourceState.STREAMING, "device open, waiting for frames")
        self._thread = threading.Thread(target=self._grab_loop, args=(cap,), name=f"{self.uri}-grab", daemon=True)
        self._thread.start()

    def _grab_loop(self, cap: Any) -> None:
        backoff_s = 0.1
        try:
            while not self._stop.is_set():
                if cap is None:
                    self._set_state(SourceState.CONNECTING, f"device lost; reopening in {backoff_s:.1f} s")
                    if self._stop.wait(backoff_s):
                        break
                    backoff_s = min(backoff_s * 2.0, self.max_backoff_s)
                    try:
                        cap = self._open_capture(self.open_timeout_s)
                    except SourceError as exc:
                        self._set_state(SourceState.CONNECTING, str(exc))
                        continue
                ok, image = cap.read()
                if not ok or image is None:
                    self._failures += 1
                    if self._failures >= 5:  # a few misses are normal while a grabber syncs
                        cap.release()
                        cap = None
                        self._failures = 0
                    else:
                        self._stop.wait(0.01)
                    continue
                self._failures = 0
                backoff_s = 0.1
                try:
                    normalised, notes = self._normalizer(image)
                except NonFiniteFrameError:
                    with self._lock:
                        self._dropped_nonfinite += 1
                    continue
                except SourceError as exc:
                    self._set_state(SourceState.CONNECTING, str(exc))
                    continue
                with self._lock:
                    frame = Frame(image=normalised, timestamp_s=time.monotonic(), index=self._count, meta=notes)
                    self._count += 1
                    self._latest = frame
                    self._cond.notify_all()
                if self._state is not SourceState.STREAMING or self._message:
                    self._set_state(SourceState.STREAMING, "")
        finally:
            if cap is not None:
                cap.release()

    def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            if self._thread.is_alive():
                log.warning("%s: grabber thread did not stop within 2 s (driver stalled)", self.uri)
            self._thread = None

    def _read(self, timeout_s: float) -> Frame | None:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self._latest is None:
                if self._state is SourceState.CLOSED:
                    raise SourceError(f"{self.uri}: source is closed")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise SourceTimeoutError(
                        f"{self.uri}: no frame within {timeout_s:g} s ({self._state.value}: {self._message})"
                    )
                self._cond.wait(remaining)
            frame, self._latest = self._latest, None  # a live source gives the newest frame
            return frame


# --------------------------------------------------------------------------------------------
# Factory
# --------------------------------------------------------------------------------------------

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off", ""}


def _parse_bool(uri: str, key: str, value: str) -> bool:
    v = value.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise SourceError(f"{uri}: option {key}={value!r} must be 1/0, true/false or yes/no")


def _parse_query(uri: str, query: str) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for key, value in urllib.parse.parse_qsl(query, keep_blank_values=True):
        if key in ("fps", "envelope_db"):
            try:
                options[key] = float(value)
            except ValueError:
                raise SourceError(f"{uri}: {key}={value!r} is not a number") from None
        elif key in ("loop", "paused", "keep_doubtful", "rf"):
            options[key] = _parse_bool(uri, key, value)
        elif key == "mask_label":
            options[key] = check_mask_label(uri, value)
        else:
            options[key] = value
    return options


def _split_path_query(uri: str) -> tuple[str, dict[str, Any]]:
    if uri.startswith("file://"):
        parsed = urllib.parse.urlparse(uri)
        return urllib.parse.unquote(parsed.path), _parse_query(uri, parsed.query)
    if "?" in uri and not Path(uri).exists():
        path, _, query = uri.partition("?")
        return path, _parse_query(uri, query)
    return uri, {}


def is_recording(path: Path) -> bool:
    """Whether ``path`` is a session recording folder (or a file inside one)."""
    from app.imaging.recording import MANIFEST_NAME

    folder = path if path.is_dir() else path.parent
    return (folder / MANIFEST_NAME).is_file()


#: Suffixes of the other file sources: such a file is never taken for DICOM by its marker.
_KNOWN_SUFFIXES = frozenset(
    {".npz", ".npy", ".mat", *VIDEO_EXTENSIONS, *IMAGE_EXTENSIONS, *SEQUENCE_EXTENSIONS, *NIFTI_SUFFIXES}
)


def _has_dicom(folder: Path) -> bool:
    from app.imaging.dicom import iter_dicom_files

    return next(iter_dicom_files(folder), None) is not None


def _file_source(uri: str, path: Path, options: dict[str, Any]) -> FrameSource:
    from app.imaging.dicom import DICOM_EXTENSIONS, is_dicom

    replay_keys = {"fps", "loop", "paused", "keep_doubtful", "mask_label", "envelope_db", "rf", "pixel_spacing_mm",
                   "roi"}  # fmt: skip
    options = dict(options)
    suffix = split_name(path)[1].lower()  # ``.nii.gz`` whole
    is_mat = suffix == ".mat"
    is_dcm = path.is_file() and (suffix in DICOM_EXTENSIONS or (suffix not in _KNOWN_SUFFIXES and is_dicom(path)))
    # a folder of DICOM images and no other images: one series (app.imaging.dicom.DicomSeriesReader)
    # (the first image found ends the look: the folder is then read in full once, when opened)
    is_dcm = is_dcm or (
        path.is_dir() and not is_recording(path) and next(_iter_folder_images(path), None) is None and _has_dicom(path)
    )
    takes_layout = is_mat or suffix in NIFTI_SUFFIXES  # app.imaging.matfile, app.imaging.nifti
    layout = options.pop("layout", None) if takes_layout else None
    crop = options.pop("crop", None) if is_dcm else None  # app.imaging.dicom
    unknown = set(options) - replay_keys
    replay_keys |= ({"layout"} if takes_layout else set()) | ({"crop"} if is_dcm else set())
    if unknown:
        known = ", ".join(sorted(replay_keys))
        raise SourceError(f"{uri}: unknown option(s) {sorted(unknown)} for a file source; known: {known}")
    if not path.exists():
        raise SourceError(f"{uri}: no such file or folder; supported sources: {SUPPORTED_URIS}")
    if is_recording(path):
        from app.imaging.recording import RecordingSource

        return RecordingSource(path if path.is_dir() else path.parent, **options)
    if is_dcm and crop is not None:
        options["crop"] = crop if isinstance(crop, bool) else _parse_bool(uri, "crop", str(crop))
    if path.is_dir() and is_dcm:
        from app.imaging.dicom import DicomSeriesSource

        return DicomSeriesSource(path, **options)
    if path.is_dir():
        return FolderSource(path, **options)
    if suffix in (".npz", ".npy"):
        return NpzSource(path, **options)
    if suffix in VIDEO_EXTENSIONS:
        return VideoSource(path, **options)
    if suffix in IMAGE_EXTENSIONS:
        return FolderSource(path, **options)
    if suffix in SEQUENCE_EXTENSIONS or suffix in NIFTI_SUFFIXES:
        from app.imaging.sequences import SequenceSource

        return SequenceSource(path, layout=layout, **options)
    if suffix == ".mat":
        from app.imaging.matfile import MatSource

        return MatSource(path, layout=layout, **options)
    from app.imaging.hdf5 import HDF5_EXTENSIONS, HdfSource

    if suffix in HDF5_EXTENSIONS:
        return HdfSource(path, **options)
    if is_dcm:  # a .dcm, or a file with the DICM marker (scanners' exports often have no suffix)
        from app.imaging.dicom import DicomSource

        return DicomSource(path, **options)
    raise SourceError(f"{uri}: unknown file type {suffix or '(none)'!r}; supported sources: {SUPPORTED_URIS}")


def make_source(uri: str | Path, **options: Any) -> FrameSource:
    """Create the source for ``uri`` without opening it.

    Parameters
    ----------
    uri : str or Path
        See the module docstring for the forms.
    **options
        Passed to the source: ``fps``, ``loop``, ``paused``, ``keep_doubtful`` for files; ``device`` and
        timeouts for ``igtl://``; the simulator's own options for ``sim:``. Options in the
        URI query (``?fps=10``) are overridden by keyword arguments.

    Raises
    ------
    SourceError
        If the URI scheme or file type is unknown or the file is missing; the message
        lists what is supported.
    """
    try:
        return _make_source(str(uri).strip(), options)
    except TypeError as exc:  # an option the chosen source does not take
        raise SourceError(f"{uri}: bad option for this kind of source: {exc}") from None


def _make_source(uri_text: str, options: dict[str, Any]) -> FrameSource:
    if not uri_text:
        raise SourceError(f"empty source URI; supported sources: {SUPPORTED_URIS}")
    scheme, sep, rest = uri_text.partition(":")
    scheme = scheme.lower()
    if sep and scheme == "sim":
        return _sim_source(uri_text, options)
    if sep and scheme == "igtl":
        from app.imaging.igtl import IgtlSource

        return IgtlSource.from_uri(uri_text, **options)
    if sep and scheme == "camera":
        number, _, query = rest.partition("?")
        try:
            index = int(number)
        except ValueError:
            raise SourceError(f"{uri_text}: camera number {number!r} is not an integer (use camera:0)") from None
        cam_options: dict[str, Any] = {}
        for key, value in _parse_query(uri_text, query).items():
            if key not in ("open_timeout_s", "max_backoff_s", "roi"):
                raise SourceError(
                    f"{uri_text}: unknown camera option {key!r}; known: open_timeout_s, max_backoff_s, roi"
                )
            if key == "roi":
                cam_options[key] = check_roi(uri_text, value)
                continue
            try:
                cam_options[key] = float(value)
            except ValueError:
                raise SourceError(f"{uri_text}: {key}={value!r} is not a number") from None
        return CameraSource(index, **{**cam_options, **options})
    if sep and len(scheme) > 1 and scheme != "file" and "/" not in scheme and "\\" not in scheme:
        raise SourceError(f"{uri_text}: unknown scheme {scheme + ':'!r}; supported sources: {SUPPORTED_URIS}")
    path_text, query_options = _split_path_query(uri_text)
    return _file_source(uri_text, Path(path_text).expanduser(), {**query_options, **options})


def _sim_source(uri: str, options: Mapping[str, Any]) -> FrameSource:
    # Imported lazily: the simulator pulls in the kinematics only when it is used.
    try:
        from app.imaging.sim_source import SimSource
    except ImportError as exc:
        raise SourceError(f"{uri}: the simulator source (app.imaging.sim_source) is not available: {exc}") from None
    return SimSource.from_uri(uri, **options)


def open_source(uri: str | Path, **options: Any) -> FrameSource:
    """Create and open the source for ``uri`` (see :func:`make_source`).

    Use it as a context manager to close it: ``with open_source("a.npz") as src: ...``.

    Raises
    ------
    SourceError
        If the URI is unknown or the source cannot be opened.
    """
    source = make_source(uri, **options)
    source.open()
    return source

"""DICOM ultrasound files as frame sources: what scanners export (a cine loop, or one image).

An Ultrasound (Multi-frame) Image file holds one frame or a loop of frames, grey
(``MONOCHROME2``, ``MONOCHROME1``) or colour (``RGB``, ``YBR_FULL``, ``YBR_FULL_422``,
``PALETTE COLOR``), uncompressed or compressed: RLE, baseline JPEG and JPEG 2000 (through
Pillow), JPEG-LS (through pyjpegls), lossless JPEG (process 14, 8 to 16 bits, through GDCM).
12-bit lossy JPEG (process 4), rare in ultrasound, needs pydicom's libjpeg plugin
(``pip install pylibjpeg pylibjpeg-libjpeg``; GPL-3, so not a dependency of this project).
Frames are decoded one at a time, so a long loop is never held whole; the header is parsed once.

- **Pace**: ``FrameTimeVector`` (ms between frames), else ``FrameTime`` (ms), else
  ``CineRate`` or ``RecommendedDisplayFrameRate`` (Hz), else 30 Hz.
- **Meta**: ``meta["pixel_spacing_mm"]`` (rows, columns) from the tissue region of
  ``SequenceOfUltrasoundRegions`` (``PhysicalDeltaX/Y`` in cm) or ``PixelSpacing``, and
  ``meta["us_region"]`` (x0, y0, x1, y1) in pixels: where the B-mode image lies in a frame
  that also carries the scanner's text and scale bars.
- **Crop**: a scanner's frame carries text, scale bars and a TGC curve around the B-mode image.
  With ``crop=True`` (the default; URI ``?crop=0`` turns it off) each frame is cut to the tissue
  region, and ``meta["crop_px"]`` (x0, y0) and ``meta["uncropped_shape"]`` say where it lay, so
  that ``venibot segment`` returns masks and centroids on the file's whole frame.
- **Masks**: DICOM carries none here; ``NAME_mask.npz`` (``masks`` (N, H, W)) or
  ``NAME_mask.png`` (one frame) beside the file holds them, on the whole frame.

A file with a ``.dcm`` / ``.dicom`` name, or with no name suffix and the ``DICM`` marker
(scanners' exports are often named ``IM_0001``), opens as this source.

**A folder of single-frame DICOM images of one series** (a scanner's export of a sweep, one
file a frame, perhaps below ``DICOM/ST000/SE000/``) opens as one source, :class:`DicomSeriesReader`:
frames in ``InstanceNumber`` order (else acquisition or content time, else file name), paced by
their acquisition or content times where those rise, each file cut to its own ultrasound region.
A folder of several series or of cine loops is refused, naming them: open one of them.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import SourceError
from app.imaging.sources import FrameReader, RawItem, ReplaySource, load_npz, natural_key

log = logging.getLogger(__name__)

#: Name suffixes read as DICOM; a file without a suffix is read when it has the marker.
DICOM_EXTENSIONS = (".dcm", ".dicom", ".dic")
#: ``RegionDataType`` of a tissue (B-mode) region in ``SequenceOfUltrasoundRegions``.
_TISSUE_REGION = 1
#: ``RegionSpatialFormat`` 1 = 2-D; ``PhysicalUnitsX/YDirection`` 3 = cm.
_CM = 3
#: Decoding plugin tried first per transfer syntax, where pydicom's own order is slower. With
#: python-gdcm installed pydicom takes GDCM first for 8-bit JPEG: 18.5 ms a 640 x 480 colour frame
#: against Pillow's 5.6 ms (session 40). Should it fail on a frame, pydicom's order is used after.
_PREFERRED_PLUGIN = {"1.2.840.10008.1.2.4.50": "pillow", "1.2.840.10008.1.2.4.51": "pillow"}


def is_dicom(path: Path) -> bool:
    """Whether ``path`` is a DICOM Part 10 file (``DICM`` at byte 128)."""
    try:
        with open(path, "rb") as f:
            f.seek(128)
            return f.read(4) == b"DICM"
    except OSError:
        return False


def _import_pydicom():
    try:
        import pydicom
        from pydicom import pixels
    except ImportError:  # pragma: no cover - a dependency of the project
        raise SourceError("DICOM files need pydicom: pip install 'pydicom>=3'") from None
    return pydicom, pixels


class DicomReader(FrameReader):
    """Random access to the frames of one DICOM file (see the module docstring)."""

    channel_order = "rgb"

    def __init__(self, path: Path, crop: bool = True):
        pydicom, self._pixels = _import_pydicom()
        self.path = path
        if not path.is_file():
            raise SourceError(f"{path}: no such file")
        try:
            # large elements (the pixel data) stay on disk until a frame is asked for
            self.ds = pydicom.dcmread(path, defer_size="1 KB")
            if "PixelData" not in self.ds:
                raise SourceError(f"{path}: a DICOM file without pixel data (a report or structured document?)")
            self._n = int(getattr(self.ds, "NumberOfFrames", 1) or 1)
            rows, cols = int(self.ds.Rows), int(self.ds.Columns)
        except (pydicom.errors.InvalidDicomError, AttributeError, ValueError, EOFError, OSError, KeyError) as exc:
            raise SourceError(
                f"{path}: not a readable DICOM image ({type(exc).__name__}: {exc}); re-export it from the scanner"
            ) from None
        self.photometric = str(getattr(self.ds, "PhotometricInterpretation", "MONOCHROME2")).strip()
        self.shape = (rows, cols)
        self.native_fps, self._times_s = self._timing()
        self.meta = self._geometry()
        self._crop = self._crop_box() if crop else None
        self._masks = self._find_masks()
        self._file = open(path, "rb")  # noqa: SIM115 - kept open for frame-by-frame decoding, closed in close()
        self._decode = self._frame_decoder()
        try:
            # a codec without a decoder, or a truncated file, is said at open; the frame is kept for the first get
            self._first: RawItem | None = self.get(0)
        except SourceError:
            self.close()
            raise

    # -- header ------------------------------------------------------------------------
    def _timing(self) -> tuple[float | None, np.ndarray | None]:
        ds = self.ds
        vector = getattr(ds, "FrameTimeVector", None)
        if vector is not None:  # ms since the previous frame; the first entry is 0
            try:
                steps_ms = np.asarray(list(vector) if not isinstance(vector, str | float | int) else [vector], float)
            except (TypeError, ValueError):
                steps_ms = np.empty(0)
            if steps_ms.shape == (self._n,) and np.isfinite(steps_ms).all() and (steps_ms[1:] > 0).all():
                times_s = np.cumsum(steps_ms) / 1000.0
                return None, times_s - times_s[0]
            log.warning("%s: FrameTimeVector has %d usable entries for %d frames; ignored", self.path,
                        steps_ms.size, self._n)  # fmt: skip
        for name, to_hz in (("FrameTime", lambda v: 1000.0 / v), ("CineRate", float),
                            ("RecommendedDisplayFrameRate", float)):  # fmt: skip
            value = getattr(ds, name, None)
            try:
                hz = to_hz(float(value)) if value not in (None, "") else None
            except (TypeError, ValueError, ZeroDivisionError):
                hz = None
            if hz is not None and np.isfinite(hz) and 0 < hz < 10_000:
                return hz, None
        return None, None

    def _geometry(self) -> dict[str, Any]:
        meta: dict[str, Any] = {}
        regions = getattr(self.ds, "SequenceOfUltrasoundRegions", None) or []
        tissue = [r for r in regions if int(getattr(r, "RegionDataType", 0) or 0) == _TISSUE_REGION] or list(regions)
        if tissue:
            r = tissue[0]
            with contextlib.suppress(AttributeError, TypeError, ValueError):
                meta["us_region"] = tuple(
                    int(getattr(r, f"RegionLocation{k}")) for k in ("MinX0", "MinY0", "MaxX1", "MaxY1")
                )
            ux, uy = getattr(r, "PhysicalUnitsXDirection", None), getattr(r, "PhysicalUnitsYDirection", None)
            dx, dy = getattr(r, "PhysicalDeltaX", None), getattr(r, "PhysicalDeltaY", None)
            if ux == _CM and uy == _CM and dx and dy:
                meta["pixel_spacing_mm"] = (abs(float(dy)) * 10.0, abs(float(dx)) * 10.0)
        spacing = getattr(self.ds, "PixelSpacing", None)
        if "pixel_spacing_mm" not in meta and spacing is not None and len(spacing) == 2:
            meta["pixel_spacing_mm"] = (float(spacing[0]), float(spacing[1]))
        return meta

    def _crop_box(self) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) inclusive of the tissue region, when it is inside and smaller than the frame."""
        region = self.meta.get("us_region")
        if region is None:
            return None
        x0, y0, x1, y1 = region
        rows, cols = self.shape
        if not (0 <= x0 < x1 < cols and 0 <= y0 < y1 < rows) or (x1 - x0 + 1, y1 - y0 + 1) == (cols, rows):
            if (x1 - x0 + 1, y1 - y0 + 1) != (cols, rows):
                log.warning("%s: ultrasound region %s lies outside the %dx%d frame; not cropped", self.path, region,
                            cols, rows)  # fmt: skip
            return None
        log.info("%s: frames cut to the ultrasound region x %d-%d, y %d-%d (?crop=0 keeps them whole)", self.path,
                 x0, x1, y0, y1)  # fmt: skip
        return region

    def _find_masks(self) -> np.ndarray | None:
        import cv2

        stem = self.path.with_suffix("") if self.path.suffix.lower() in DICOM_EXTENSIONS else self.path
        npz, png = stem.with_name(stem.name + "_mask.npz"), stem.with_name(stem.name + "_mask.png")
        masks = None
        if npz.is_file():
            try:
                masks = np.asarray(load_npz(npz).get("masks"))
            except Exception as exc:  # noqa: BLE001 - any failure to read the mask file is the same error
                raise SourceError(f"{npz}: cannot read the masks ({type(exc).__name__}: {exc})") from None
        elif png.is_file():
            image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise SourceError(f"{png}: cannot decode the mask image")
            masks = image[np.newaxis]
        if masks is not None and (masks.ndim != 3 or masks.shape != (self._n, *self.shape)):
            raise SourceError(
                f"{self.path}: its masks have shape {masks.shape}; expected ({self._n}, {self.shape[0]}, "
                f"{self.shape[1]}), one per frame"
            )
        return masks  # binarised with the frame (app.imaging.sources.binarize_mask)

    # -- frames ------------------------------------------------------------------------
    def _frame_decoder(self) -> Callable[[int], np.ndarray]:
        """Decode frame ``index``; the header is parsed once here, not again for every frame.

        The pixel data's file offset and the decoding options come from the header read at open
        (the pixel data itself was deferred). Where that is not at hand, pydicom parses the file's
        header for each frame instead (slower, same pixels).
        """
        pixels, f = self._pixels, self._file

        def reparse(index: int) -> np.ndarray:
            f.seek(0)
            return pixels.pixel_array(f, index=index)

        syntax = self.ds.file_meta.get("TransferSyntaxUID")
        if syntax is not None and syntax.is_deflated:  # pydicom inflated the whole file at open; decode from that
            return lambda index: pixels.pixel_array(self.ds, index=index)
        try:
            elem = self.ds.get_item("PixelData", keep_deferred=True)  # not read: only where it lies
            offset = int(elem.value_tell)
            options = dict(pixels.as_pixel_options(self.ds), transfer_syntax_uid=syntax, pixel_keyword="PixelData")
            if not syntax.is_implicit_VR:
                options["pixel_vr"] = str(elem.VR)
            decoder = pixels.get_decoder(syntax)
            prefer = _PREFERRED_PLUGIN.get(str(syntax))
            if prefer in decoder.available_plugins and int(getattr(self.ds, "BitsStored", 8) or 8) <= 8:
                options["decoding_plugin"] = prefer
        except Exception as exc:  # noqa: BLE001 - any gap in the header means the general path
            log.debug("%s: frames decoded with the header parsed for each (%s: %s)", self.path, type(exc).__name__, exc)
            return reparse
        validated = False

        def cached(index: int) -> np.ndarray:
            nonlocal validated
            f.seek(offset)
            try:
                image = decoder.as_array(f, index=index, validate=not validated, **options)[0]
            except Exception as exc:  # noqa: BLE001 - the preferred plugin failed: pydicom's own order from now on
                if "decoding_plugin" not in options:
                    raise
                log.info("%s: %s could not decode frame %d (%s); using pydicom's plugin order", self.path,
                         options.pop("decoding_plugin"), index, exc)  # fmt: skip
                f.seek(offset)
                image = decoder.as_array(f, index=index, validate=not validated, **options)[0]
            validated = True
            return image

        return cached

    def __len__(self) -> int:
        return self._n

    def get(self, index: int) -> RawItem | None:
        if index >= self._n:
            return None
        first, self._first = getattr(self, "_first", None), None
        if index == 0 and first is not None:
            return first
        try:
            image = self._decode(index)
        except Exception as exc:  # noqa: BLE001 - decoders raise many types; all mean this frame is unreadable
            raise SourceError(
                f"{self.path}: frame {index} cannot be decoded ({type(exc).__name__}: {exc}); {self._why_undecodable()}"
            ) from None
        image = self._to_display(image)
        ts = None
        if self._times_s is not None:
            ts = float(self._times_s[index])
        meta = dict(self.meta)
        if self._n > 1:
            meta["frame"] = index
        mask = None if self._masks is None else self._masks[index]
        if self._crop is not None:
            x0, y0, x1, y1 = self._crop
            meta["crop_px"], meta["uncropped_shape"] = (x0, y0), tuple(image.shape[:2])
            image = image[y0 : y1 + 1, x0 : x1 + 1]
            mask = None if mask is None else mask[y0 : y1 + 1, x0 : x1 + 1]
        return RawItem(image=image, timestamp_s=ts, mask=mask, meta=meta)

    def _why_undecodable(self) -> str:
        """What a frame that failed to decode most likely means, and what to do."""
        syntax = self.ds.file_meta.get("TransferSyntaxUID")
        if syntax is None or not syntax.is_compressed:
            return "the file is truncated or damaged; re-export or re-copy it"
        bits = int(getattr(self.ds, "BitsStored", 8) or 8)
        if syntax == "1.2.840.10008.1.2.4.51" and bits > 8:  # JPEG Extended, 12-bit
            return ("12-bit lossy JPEG (process 4) needs pydicom's libjpeg plugin: pip install pylibjpeg "
                    "pylibjpeg-libjpeg (GPL-3), or re-export the loop uncompressed")  # fmt: skip
        try:
            available = self._pixels.get_decoder(syntax).is_available
        except (NotImplementedError, ValueError):
            available = False
        if not available:
            return (f"no decoder for {syntax.name} is installed here (pydicom's plugins: pip install pylibjpeg "
                    "pylibjpeg-libjpeg pylibjpeg-openjpeg, or python-gdcm), or re-export the loop uncompressed")  # fmt: skip
        return f"its {syntax.name} data is truncated or damaged; re-export or re-copy it"

    def _to_display(self, image: np.ndarray) -> np.ndarray:
        if self.photometric == "MONOCHROME1":  # 0 is white
            top = np.iinfo(image.dtype).max if np.issubdtype(image.dtype, np.integer) else float(image.max())
            bits = int(getattr(self.ds, "BitsStored", 0) or 0)
            if np.issubdtype(image.dtype, np.integer) and 0 < bits < image.dtype.itemsize * 8:
                top = 2**bits - 1
            return (top - image).astype(image.dtype)
        if self.photometric == "PALETTE COLOR":
            return self._pixels.apply_color_lut(image, self.ds)
        return image

    def close(self) -> None:
        f, self._file = getattr(self, "_file", None), None
        if f is not None:
            f.close()


class DicomSource(ReplaySource):
    """Replay of a DICOM ultrasound file (see :class:`DicomReader`), at its frame time or 30 fps."""

    def __init__(self, path: str | Path, crop: bool = True, **options: Any):
        """``crop``: cut frames to the ultrasound region; ``options``: :class:`ReplaySource`'s."""
        path = Path(path)
        super().__init__(str(path), lambda: DicomReader(path, crop=crop), **options)


# -- a folder of single-frame images of one series -------------------------------------------
def _moment(ds: Any, date_name: str, time_name: str, datetime_name: str) -> datetime.datetime | None:
    """A frame's acquisition (or content) date and time, if its header gives them."""
    from pydicom.valuerep import DA, DT, TM

    try:
        if getattr(ds, datetime_name, ""):
            return DT(str(getattr(ds, datetime_name))).replace(tzinfo=None)
        if getattr(ds, time_name, ""):
            day = DA(str(getattr(ds, date_name))) if getattr(ds, date_name, "") else datetime.date(2000, 1, 1)
            return datetime.datetime.combine(day, TM(str(getattr(ds, time_name))))
    except (TypeError, ValueError, OverflowError):
        return None
    return None


def iter_dicom_files(folder: Path) -> Iterator[Path]:
    """DICOM files under ``folder`` (``.dcm`` names, or no suffix with the marker), as found."""
    return (p for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".")
            and (p.suffix.lower() in DICOM_EXTENSIONS or (not p.suffix and is_dicom(p))))  # fmt: skip


def dicom_files_in(folder: Path) -> list[Path]:
    """DICOM files under ``folder``, in natural order."""
    return sorted(iter_dicom_files(folder), key=lambda p: natural_key(str(p.relative_to(folder))))


def series_files(folder: Path) -> tuple[list[Path], np.ndarray | None]:
    """The image files of the one DICOM series under ``folder``, in frame order, and their times (s).

    Files without pixel data (``DICOMDIR``, reports) are skipped.

    Raises
    ------
    SourceError
        If the folder holds no DICOM image, several series, multi-frame files (cine loops, each
        a source of its own) or images of different sizes: the message names them.
    """
    pydicom, _ = _import_pydicom()
    headers = []
    for path in dicom_files_in(folder):
        try:
            ds = pydicom.dcmread(path, stop_before_pixels=True, specific_tags=None)
        except (pydicom.errors.InvalidDicomError, AttributeError, ValueError, EOFError, OSError, KeyError) as exc:
            raise SourceError(f"{path}: not a readable DICOM file ({type(exc).__name__}: {exc})") from None
        if "Rows" not in ds or "Columns" not in ds:
            continue  # DICOMDIR, structured reports, presentation states: no image
        headers.append((path, ds))
    if not headers:
        raise SourceError(f"{folder}: no DICOM image files in this folder or below it")
    loops = [p.name for p, ds in headers if int(getattr(ds, "NumberOfFrames", 1) or 1) > 1]
    if len(headers) == 1:  # one image or one cine loop: that file is the source
        return [headers[0][0]], None
    series: dict[str, list[Path]] = {}
    for p, ds in headers:
        series.setdefault(str(getattr(ds, "SeriesInstanceUID", "") or ""), []).append(p)
    if loops or len(series) > 1:
        what = (f"{len(loops)} multi-frame file(s) ({', '.join(loops[:3])})" if loops
                else f"{len(series)} series (" + "; ".join(f"{len(v)} file(s) from {v[0].relative_to(folder)}"
                                                          for v in list(series.values())[:3]) + ")")  # fmt: skip
        raise SourceError(
            f"{folder}: holds {what}; a folder is read as one series of single-frame images, so open one "
            "of the files or the series' own folder as the source"
        )
    sizes = {(int(ds.Rows), int(ds.Columns)) for _, ds in headers}
    if len(sizes) > 1:
        raise SourceError(f"{folder}: its images have different sizes {sorted(sizes)}; one series has one size")

    def number(ds: Any) -> int | None:
        try:
            return int(ds.InstanceNumber)
        except (AttributeError, TypeError, ValueError):
            return None

    moments = [
        _moment(ds, "AcquisitionDate", "AcquisitionTime", "AcquisitionDateTime")
        or _moment(ds, "ContentDate", "ContentTime", "ContentDateTime")
        for _, ds in headers
    ]
    known = [m for m in moments if m is not None]
    times = [None if m is None else (m - min(known)).total_seconds() for m in moments]
    numbers = [number(ds) for _, ds in headers]
    order = list(range(len(headers)))  # natural file-name order
    if None not in numbers and len(set(numbers)) == len(numbers):
        order.sort(key=lambda k: numbers[k])
    elif None not in times and len(set(times)) == len(times):
        order.sort(key=lambda k: times[k])
    else:
        log.warning("%s: no unique InstanceNumber or acquisition time; frames in file-name order", folder)
    stamps = None
    if None not in times:
        t = np.array([times[k] for k in order], float)
        if len(t) > 1 and (np.diff(t) > 0).all():
            stamps = t - t[0]
        elif len(t) > 1:
            log.info("%s: acquisition times do not rise frame by frame; replayed at the default rate", folder)
    log.info("%s: one DICOM series of %d images", folder, len(headers))
    return [headers[k][0] for k in order], stamps


class DicomSeriesReader(FrameReader):
    """The frames of a folder of single-frame DICOM images of one series (see the module docstring)."""

    channel_order = "rgb"

    def __init__(self, folder: Path, crop: bool = True):
        self.path = folder
        self.files, self._times_s = series_files(folder)
        self._crop = crop
        self._first: DicomReader | None = DicomReader(self.files[0], crop=crop)  # the series' spacing and pace
        self.meta = dict(self._first.meta)
        self.native_fps = None if self._times_s is not None else self._first.native_fps
        self.shape = self._first.shape
        # a folder holding a single file (perhaps a cine loop) is that file, kept open
        self._single = self._first if len(self.files) == 1 else None
        self._n = len(self._single) if self._single is not None else len(self.files)

    def __len__(self) -> int:
        return self._n

    def get(self, index: int) -> RawItem | None:
        if index >= self._n:
            return None
        if self._single is not None:
            item = self._single.get(index)
            assert item is not None
            item.meta["file"] = self.files[0].name
            return item
        if index == 0 and self._first is not None:
            reader, self._first = self._first, None
        else:
            reader = DicomReader(self.files[index], crop=self._crop)
        try:
            item = reader.get(0)
        finally:
            reader.close()
        assert item is not None
        item.meta["frame"], item.meta["file"] = index, str(self.files[index].relative_to(self.path))
        if self._times_s is not None:
            item.timestamp_s = float(self._times_s[index])
        return item

    def close(self) -> None:
        for name in ("_first", "_single"):
            reader = getattr(self, name, None)
            setattr(self, name, None)
            if reader is not None:
                reader.close()


class DicomSeriesSource(ReplaySource):
    """Replay of a folder of single-frame DICOM images of one series (:class:`DicomSeriesReader`)."""

    def __init__(self, folder: str | Path, crop: bool = True, **options: Any):
        """``crop``: cut frames to each file's ultrasound region; ``options``: :class:`ReplaySource`'s."""
        folder = Path(folder)
        super().__init__(str(folder), lambda: DicomSeriesReader(folder, crop=crop), **options)

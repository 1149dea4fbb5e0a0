"""Image sequence files of medical-imaging tools: MetaImage (``.mha`` / ``.mhd``), NRRD and NIfTI.

PLUS (``.igs.mha``, ``.seq.mha``, ``.seq.nrrd``), 3D Slicer, ITK and most ultrasound
simulators write these. Both store a header that declares the array (type, sizes, byte
order, compression) and then the data, fastest axis first: a stack of B-mode frames is
``x (columns), y (rows), frame``. :func:`read_sequence` returns it as frames (N, H, W[, C])
with the per-frame fields PLUS adds (``Seq_Frame0000_Timestamp``, ``..._ImageStatus``).
Uncompressed data is memory-mapped, so a long sequence is not read whole. NIfTI files
(``.nii``, ``.nii.gz``) are read by :mod:`app.imaging.nifti` into the same form.

Only the header is parsed as text; nothing in a file is evaluated.
"""

from __future__ import annotations

import bz2
import gzip
import logging
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import SourceError
from app.imaging.sources import MASK_SUFFIXES, FrameReader, RawItem, ReplaySource, is_nifti_name, split_name

log = logging.getLogger(__name__)

#: Longest header read (PLUS writes a few lines per frame: 100,000 frames fit).
MAX_HEADER_BYTES = 256 * 2**20

_MET_TYPES = {
    "MET_UCHAR": "u1", "MET_CHAR": "i1", "MET_USHORT": "u2", "MET_SHORT": "i2", "MET_UINT": "u4",
    "MET_INT": "i4", "MET_ULONG_LONG": "u8", "MET_LONG_LONG": "i8", "MET_FLOAT": "f4", "MET_DOUBLE": "f8",
}  # fmt: skip
_NRRD_TYPES = {
    **dict.fromkeys(("signed char", "int8", "int8_t"), "i1"),
    **dict.fromkeys(("uchar", "unsigned char", "uint8", "uint8_t"), "u1"),
    **dict.fromkeys(("short", "short int", "signed short", "signed short int", "int16", "int16_t"), "i2"),
    **dict.fromkeys(("ushort", "unsigned short", "unsigned short int", "uint16", "uint16_t"), "u2"),
    **dict.fromkeys(("int", "signed int", "int32", "int32_t"), "i4"),
    **dict.fromkeys(("uint", "unsigned int", "uint32", "uint32_t"), "u4"),
    **dict.fromkeys(("longlong", "long long", "long long int", "signed long long", "int64", "int64_t"), "i8"),
    **dict.fromkeys(("ulonglong", "unsigned long long", "unsigned long long int", "uint64", "uint64_t"), "u8"),
    "float": "f4",
    "double": "f8",
}
_COLOUR_KINDS = {"rgb-color", "hsv-color", "xyz-color", "rgba-color", "3-color", "4-color", "vector", "3-vector",
                 "4-vector", "list"}  # fmt: skip
_FRAME_FIELD = re.compile(r"Seq_Frame(\d+)_(\w+)$")
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


@dataclass
class ImageSequence:
    """Frames of a sequence file and what its header says about each frame."""

    frames: np.ndarray  # (N, H, W) or (N, H, W, C); a memory map where the data is stored raw
    timestamps_s: np.ndarray | None  # (N,) PLUS Seq_FrameNNNN_Timestamp, when every frame has one
    valid: np.ndarray | None  # (N,) bool: PLUS Seq_FrameNNNN_ImageStatus == OK
    orientation: str | None  # PLUS UltrasoundImageOrientation (MF: rows go away from the probe)
    meta: dict = field(default_factory=dict)  # per-file notes every frame carries (pixel_spacing_mm)


def read_sequence(path: str | Path, layout: str | None = None) -> ImageSequence:
    """Read a MetaImage, NRRD or NIfTI file (2-D image, 3-D stack, or a stack of colour frames).

    ``layout``: a NIfTI file's voxel axes (:data:`app.imaging.nifti.LAYOUTS`); other files say theirs.

    Raises
    ------
    SourceError
        On a missing, truncated or malformed file, or one this reader does not cover
        (split data files, 4-D data); the message names the file and the problem.
    """
    path = Path(path)
    if is_nifti_name(path):
        from app.imaging.nifti import read_nifti

        return read_nifti(path, layout)
    if layout is not None:
        raise SourceError(f"{path}: layout={layout!r}; only NIfTI and MATLAB files take a layout (this header says it)")
    try:
        if path.suffix.lower() in (".nrrd", ".nhdr"):
            return _read_nrrd(path)
        return _read_metaimage(path)
    except SourceError:
        raise
    except FileNotFoundError as exc:
        raise SourceError(f"{path}: no such file ({exc.filename})") from None
    except (OSError, ValueError, EOFError, zlib.error) as exc:
        raise SourceError(
            f"{path}: cannot read the file ({type(exc).__name__}: {exc}); it may be truncated or not what its "
            "name says — re-export or re-copy it"
        ) from None


def _header_lines(raw, path: Path, end) -> list[str]:
    """Text lines up to and including the one for which ``end(line)`` is true (or the end of the file)."""
    lines: list[str] = []
    size = 0
    while True:
        line = raw.readline()
        if not line:
            return lines
        size += len(line)
        if size > MAX_HEADER_BYTES:
            raise SourceError(f"{path}: header longer than {MAX_HEADER_BYTES} bytes; not a sequence file")
        text = line.decode("latin-1").rstrip("\r\n")
        lines.append(text)
        if end(text):
            return lines


def _frame_fields(path: Path, fields: dict[str, str], n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """PLUS per-frame timestamps (when every frame has one) and image status."""
    stamps: dict[int, float] = {}
    status: dict[int, str] = {}
    for key, value in fields.items():
        m = _FRAME_FIELD.match(key)
        if m is None:
            continue
        i, name = int(m.group(1)), m.group(2).lower()
        if name == "timestamp":
            stamps[i] = float(value) if _NUMBER.fullmatch(value.strip()) else np.nan
        elif name == "imagestatus":
            status[i] = value.strip().upper()
    timestamps = None
    if stamps:
        ts = np.array([stamps.get(i, np.nan) for i in range(n)])
        if np.isfinite(ts).all() and (np.diff(ts) >= 0).all():
            timestamps = ts
        else:
            log.warning(
                "%s: frame timestamps missing for some frames or not increasing; replayed at a fixed rate", path
            )
    valid = np.array([status.get(i, "OK") == "OK" for i in range(n)]) if status else None
    return timestamps, valid


def _data_array(path: Path, source: Path, offset: int, dtype: np.dtype, count: int, encoding: str) -> np.ndarray:
    """``count`` values of ``dtype`` from ``source`` at ``offset``: memory-mapped when raw."""
    if count <= 0:
        raise SourceError(f"{path}: the header declares an empty image")
    if encoding == "raw":
        available = source.stat().st_size - offset
        if available < count * dtype.itemsize:
            raise SourceError(
                f"{path}: the data holds {max(available, 0)} bytes, the header declares {count * dtype.itemsize}; "
                "the file is truncated"
            )
        return np.memmap(source, dtype=dtype, mode="r", offset=offset, shape=(count,))
    with open(source, "rb") as f:
        f.seek(offset)
        blob = f.read()
    if encoding == "zlib":
        data = zlib.decompress(blob)
    elif encoding == "gzip":
        data = gzip.decompress(blob)
    elif encoding == "bzip2":
        data = bz2.decompress(blob)
    else:  # ascii
        values = np.array(blob.decode("latin-1").split(), dtype=np.float64)
        if values.size < count:
            raise SourceError(f"{path}: {values.size} values, the header declares {count}; the file is truncated")
        return values[:count].astype(dtype)
    if len(data) < count * dtype.itemsize:
        raise SourceError(
            f"{path}: the data unpacks to {len(data)} bytes, the header declares {count * dtype.itemsize}; "
            "the file is truncated"
        )
    return np.frombuffer(data, dtype=dtype, count=count)


def _as_frames(path: Path, flat: np.ndarray, sizes: list[int], channels: int) -> np.ndarray:
    """Sizes fastest first (x, y[, frames]) plus channels -> (N, H, W[, C])."""
    if len(sizes) == 2:
        sizes = [*sizes, 1]
    if len(sizes) != 3:
        raise SourceError(f"{path}: {len(sizes)}-D data; expected a 2-D image or a 3-D stack of frames")
    width, height, n = sizes
    shape = (n, height, width, channels) if channels > 1 else (n, height, width)
    return flat.reshape(shape)


def _read_metaimage(path: Path) -> ImageSequence:
    with open(path, "rb") as raw:
        lines = _header_lines(raw, path, lambda t: t.split("=", 1)[0].strip().lower() == "elementdatafile")
        offset = raw.tell()
    fields: dict[str, str] = {}
    for line in lines:
        key, sep, value = line.partition("=")
        if sep:
            fields[key.strip()] = value.strip()
    lower = {k.lower(): v for k, v in fields.items()}
    if "elementdatafile" not in lower or "dimsize" not in lower:
        raise SourceError(f"{path}: not a MetaImage file (no DimSize / ElementDataFile in its header)")
    element = lower.get("elementtype", "").upper().removesuffix("_ARRAY")  # MET_UCHAR_ARRAY: channels
    if element not in _MET_TYPES:
        raise SourceError(f"{path}: ElementType {element or '(none)'!r} is not supported; known: {sorted(_MET_TYPES)}")
    msb = any(lower.get(k, "false").lower() == "true" for k in ("binarydatabyteordermsb", "elementbyteordermsb"))
    dtype = np.dtype(_MET_TYPES[element]).newbyteorder(">" if msb else "<")
    sizes = [int(v) for v in lower["dimsize"].split()]
    channels = int(lower.get("elementnumberofchannels", "1"))
    count = int(np.prod(sizes, dtype=np.int64)) * channels
    target = lower["elementdatafile"]
    if target.upper() == "LOCAL":
        source = path
    elif target.upper() == "LIST" or "%" in target or len(target.split()) > 1:
        raise SourceError(f"{path}: ElementDataFile {target!r} splits the data over several files; not supported")
    else:
        source, offset = path.parent / target, int(lower.get("headersize", "0"))
        if offset == -1:  # the data is the file's last bytes
            offset = source.stat().st_size - count * dtype.itemsize
    if lower.get("binarydata", "true").lower() == "false":
        encoding = "ascii"
    elif lower.get("compresseddata", "false").lower() == "true":
        encoding = "zlib"
    else:
        encoding = "raw"
    frames = _as_frames(path, _data_array(path, source, offset, dtype, count, encoding), sizes, channels)
    timestamps, valid = _frame_fields(path, fields, frames.shape[0])
    spacing = (lower.get("elementspacing") or lower.get("elementsize") or "").split()
    meta = _spacing_meta(path, spacing[:2])
    return ImageSequence(frames, timestamps, valid, lower.get("ultrasoundimageorientation"), meta)


def _spacing_meta(path: Path, xy_mm: list) -> dict:
    """``{"pixel_spacing_mm": (rows, cols)}`` from a header's (x, y) spacing, if it says one.

    A spacing of exactly 1 x 1 is taken as none: PLUS and many writers put 1 there when the
    image's geometry is held elsewhere (the ImageToReference transform), and a 1 mm pixel would
    make a 640 x 480 frame 64 cm wide.
    """
    try:
        x_mm, y_mm = (abs(float(v)) for v in xy_mm)
    except (TypeError, ValueError):
        return {}
    if not (np.isfinite(x_mm) and np.isfinite(y_mm) and x_mm > 0 and y_mm > 0) or (x_mm, y_mm) == (1.0, 1.0):
        if (x_mm, y_mm) == (1.0, 1.0):
            log.info("%s: pixel spacing 1 x 1 taken as not given (?pixel_spacing_mm= gives it)", path)
        return {}
    return {"pixel_spacing_mm": (y_mm, x_mm)}


def _read_nrrd(path: Path) -> ImageSequence:
    with open(path, "rb") as raw:
        magic = raw.read(8)
        if not re.fullmatch(rb"NRRD000[1-5]", magic):
            raise SourceError(f"{path}: not an NRRD file (it starts {magic!r}, not NRRD0001 ... NRRD0005)")
        raw.readline()
        lines = _header_lines(raw, path, lambda t: t == "")
        offset = raw.tell()
    spec: dict[str, str] = {}  # fields ("sizes: 70 70 5")
    pairs: dict[str, str] = {}  # key/value pairs ("Seq_Frame0000_Timestamp:=1.5")
    for line in lines:
        if not line or line.startswith("#"):
            continue
        key, sep, value = line.partition(":=")
        if sep:
            pairs[key] = value
            continue
        key, sep, value = line.partition(": ")
        if not sep:
            raise SourceError(f"{path}: malformed NRRD header line {line[:80]!r}")
        spec[key.strip().lower()] = value.strip()
    for needed in ("type", "dimension", "sizes", "encoding"):
        if needed not in spec:
            raise SourceError(f"{path}: the NRRD header has no {needed!r} field")
    kind = spec["type"].lower()
    if kind not in _NRRD_TYPES:
        raise SourceError(f"{path}: NRRD type {kind!r} is not supported")
    dtype = np.dtype(_NRRD_TYPES[kind]).newbyteorder(">" if spec.get("endian", "little") == "big" else "<")
    sizes = [int(v) for v in spec["sizes"].split()]
    if len(sizes) != int(spec["dimension"]):
        raise SourceError(f"{path}: 'dimension: {spec['dimension']}' but {len(sizes)} sizes")
    encoding = {"raw": "raw", "gzip": "gzip", "gz": "gzip", "bzip2": "bzip2", "bz2": "bzip2", "ascii": "ascii",
                "text": "ascii", "txt": "ascii"}.get(spec["encoding"].lower())  # fmt: skip
    if encoding is None:
        raise SourceError(f"{path}: NRRD encoding {spec['encoding']!r} is not supported")
    target = spec.get("data file", spec.get("datafile"))
    source = path
    if target is not None:
        if target.upper().startswith("LIST") or len(target.split()) > 1:
            raise SourceError(f"{path}: 'data file: {target}' splits the data over several files; not supported")
        source, offset = path.parent / target, 0
    skip = int(spec.get("byte skip", "0"))
    count = int(np.prod(sizes, dtype=np.int64))
    if skip == -1 and encoding == "raw":
        offset = source.stat().st_size - count * dtype.itemsize
    elif skip > 0:
        offset += skip
    kinds = spec.get("kinds", "").lower().split()
    channels = 1
    if (len(sizes) == 4 and sizes[0] in (1, 3, 4)) or (
        len(sizes) == 3 and kinds and kinds[0] in _COLOUR_KINDS and sizes[0] in (3, 4)
    ):
        channels, sizes = sizes[0], sizes[1:]  # colour (or single-channel) axis first: (C, x, y[, frames])
    frames = _as_frames(path, _data_array(path, source, max(offset, 0), dtype, count, encoding), sizes, channels)
    timestamps, valid = _frame_fields(path, pairs, frames.shape[0])
    return ImageSequence(
        frames, timestamps, valid, pairs.get("UltrasoundImageOrientation"), _spacing_meta(path, _nrrd_xy_mm(spec))
    )


def _nrrd_xy_mm(spec: dict[str, str]) -> list:
    """The (x, y) spacing of an NRRD header: ``spacings``, else the lengths of ``space directions``."""
    if "spacings" in spec:
        return [v for v in spec["spacings"].split() if v.lower() != "nan"][:2]
    directions = re.findall(r"\(([^)]*)\)", spec.get("space directions", ""))
    try:
        lengths = [float(np.linalg.norm([float(v) for v in d.split(",")])) for d in directions]
    except ValueError:
        return []
    return lengths[:2]


class SequenceReader(FrameReader):
    """A MetaImage / NRRD / NIfTI sequence (:func:`read_sequence`); ``NAME_mask.EXT`` beside it (or
    another of :data:`~app.imaging.sources.MASK_SUFFIXES`: ``NAME_seg``, 3D Slicer's ``NAME-label``, ...)
    holds masks.

    A frame PLUS marked invalid (``ImageStatus`` other than ``OK``) is damaged: skipped, or
    delivered flagged by a source opened with ``keep_doubtful``.
    """

    def __init__(self, path: Path, layout: str | None = None):
        """``layout``: a NIfTI file's voxel axes (:data:`app.imaging.nifti.LAYOUTS`; default ITK's)."""
        self.path, self._layout = path, layout
        seq = read_sequence(path, layout)
        self.frames, self.timestamps_s, self.valid, self.meta = seq.frames, seq.timestamps_s, seq.valid, seq.meta
        if seq.orientation and seq.orientation.strip().upper()[1:2] == "N":
            log.warning(
                "%s: UltrasoundImageOrientation %s: row 0 is the far side; frames are used as stored "
                "(the network expects rows going away from the probe)",
                path,
                seq.orientation,
            )
        self.masks = self._find_masks()

    def _find_masks(self) -> np.ndarray | None:
        stem, suffix = split_name(self.path)
        for end in MASK_SUFFIXES:
            mask_path = self.path.with_name(f"{stem}{end}{suffix}")
            if not mask_path.is_file():
                continue
            masks = read_sequence(mask_path, self._layout).frames
            if masks.shape[:3] != self.frames.shape[:3]:
                raise SourceError(
                    f"{mask_path}: masks {masks.shape[:3]} do not match the frames {self.frames.shape[:3]} "
                    f"of {self.path.name}"
                )
            log.info("%s: masks from %s", self.path, mask_path.name)
            return masks
        return None

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def calibrate(self, normalizer) -> None:
        normalizer.calibrate(self.frames)

    def get(self, index: int) -> RawItem | None:
        if index >= len(self):
            return None
        ts = None if self.timestamps_s is None else float(self.timestamps_s[index])
        if self.valid is not None and not self.valid[index]:
            return RawItem(image=None, timestamp_s=ts, meta={"damaged": "ImageStatus is not OK"})
        image = self.frames[index]  # any byte order: the source's ImageNormalizer converts it
        mask = None if self.masks is None else np.asarray(self.masks[index])  # binarised by the source (binarize_mask)
        return RawItem(image=image, timestamp_s=ts, mask=mask, meta=dict(self.meta))


class SequenceSource(ReplaySource):
    """Replay of a MetaImage / NRRD / NIfTI sequence (see :class:`SequenceReader`), at its timestamps or 30 fps."""

    def __init__(self, path: str | Path, layout: str | None = None, **options: Any):
        """``layout``: a NIfTI file's voxel axes; ``options``: :class:`ReplaySource`'s (``fps``, ``loop``,
        ``paused``, ``keep_doubtful``)."""
        path = Path(path)
        if layout is not None and is_nifti_name(path):
            from app.imaging.nifti import check_layout

            check_layout(path, layout)
        super().__init__(str(path), lambda: SequenceReader(path, layout), **options)

"""Vein-segmentation datasets: simulate, import a folder of real frames, load and validate.

File layout (an ``.npz``, i.e. a zip of ``.npy`` members, readable with ``numpy.load``):

==================  =====================  ==================================================
member              dtype, shape           meaning
==================  =====================  ==================================================
``frames``          uint8 (N, 70, 70)      B-mode frames, row 0 at the probe face
``masks``           uint8 (N, 70, 70)      vein lumen {0, 1}; use only where ``labeled``
``volunteer``       int32 (N,)             volunteer id (0-based)
``labeled``         bool (N,)              the frame's mask may be used for supervision
``centroid_px``     float32 (N, 2)         (x=col, y=row) of the mask; NaN when empty
``condition``       uint8 (N,)             :class:`Condition` code (simulated; imported: 255)
``condition_names`` <U (K,)                names of the codes, index = code
``volunteer_names`` <U (V,)                volunteer folder names (import) or ``sim-<i>``
==================  =====================  ==================================================

Simulated sets follow the paper's protocol: the first ``labeled`` volunteers are labeled,
the others unlabeled (their true masks are still stored, for evaluation only). Writing
streams member by member to disk (bounded memory for any N) into a temporary name that
is renamed only once complete, so an interrupted run never leaves a file that looks whole.
"""

from __future__ import annotations

import enum
import logging
import math
import os
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.errors import SourceError
from app.imaging.anatomy import POPULATIONS
from app.imaging.dicom import DICOM_EXTENSIONS, is_dicom
from app.imaging.hdf5 import HDF5_EXTENSIONS
from app.imaging.intensity import IntensityMap
from app.imaging.simulator import ForearmSimulator, ProbeGeometry, ProbePose, ScanState
from app.imaging.source import FRAME_SHAPE
from app.imaging.sources import (
    NIFTI_SUFFIXES,
    SEQUENCE_EXTENSIONS,
    LabelWatch,
    binarize_mask,
    check_mask_label,
    check_roi,
    cut_to_roi,
    mask_base,
    split_name,
)

log = logging.getLogger(__name__)


class Condition(enum.IntEnum):
    """Scan condition of a simulated frame (paper Sec. III: pressure and contact failures)."""

    NOMINAL = 0
    COMPRESSED = 1  # pressure visibly flattens the vein
    COLLAPSED = 2  # pressure closes the vein: empty mask
    AIR_GAP = 3  # probe above the skin: all-black frame, empty mask
    PARTIAL_CONTACT = 4  # the flat probe misses the curved arm at the sides
    NEEDLE = 5  # a needle in plane (coupled scans)


#: Code stored for frames whose condition is unknown (imported real data).
CONDITION_UNKNOWN = 255

_REQUIRED = ("frames", "masks", "volunteer", "labeled")


@dataclass(frozen=True, slots=True)
class Dataset:
    """A loaded, validated dataset (see the module docstring for the layout).

    Attributes
    ----------
    frames, masks : ndarray, (N, 70, 70) uint8
    volunteer : ndarray, (N,) int32
    labeled : ndarray, (N,) bool
    centroid_px : ndarray, (N, 2) float32
        NaN rows where the mask is empty (computed from the masks when the file lacks it).
    condition : ndarray, (N,) uint8
    condition_names : tuple[str, ...]
    volunteer_names : tuple[str, ...]
    path : str
    """

    frames: np.ndarray
    masks: np.ndarray
    volunteer: np.ndarray
    labeled: np.ndarray
    centroid_px: np.ndarray
    condition: np.ndarray
    condition_names: tuple[str, ...]
    volunteer_names: tuple[str, ...]
    path: str

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def summary(self) -> dict:
        """Counts for a quick look (CLI ``dataset info``)."""
        empty = ~self.masks.reshape(len(self), -1).any(axis=1)
        return {
            "path": self.path,
            "frames": len(self),
            "volunteers": int(np.unique(self.volunteer).size),
            "labeled_frames": int(self.labeled.sum()),
            "labeled_volunteers": int(np.unique(self.volunteer[self.labeled]).size),
            "empty_masks": int(empty.sum()),
            "conditions": {
                (self.condition_names[c] if c < len(self.condition_names) else str(c)): int(n)
                for c, n in zip(*np.unique(self.condition, return_counts=True), strict=True)
            },
        }


def mask_centroids(masks: np.ndarray) -> np.ndarray:
    """(x=col, y=row) mean of each mask's pixels, NaN for empty masks; (N, 2) float32."""
    n = masks.shape[0]
    out = np.full((n, 2), np.nan, np.float32)
    flat = masks.reshape(n, -1).astype(bool)
    counts = flat.sum(axis=1)
    rows = np.arange(masks.shape[1], dtype=np.float64)
    cols = np.arange(masks.shape[2], dtype=np.float64)
    ok = counts > 0
    if ok.any():
        m = masks[ok].astype(np.float64)
        out[ok, 0] = (m.sum(axis=1) @ cols) / counts[ok]
        out[ok, 1] = (m.sum(axis=2) @ rows) / counts[ok]
    return out


# --------------------------------------------------------------------------- writing
class NpzStreamWriter:
    """Write an ``.npz`` member by member with bounded memory.

    Each member's rows are appended to their own temporary file next to the output;
    :meth:`finish` checks every member is complete, writes each as an ``.npy`` (format 2.0
    header, then the rows) into a zip64 archive under a temporary name and renames it into
    place. :meth:`abort` (or leaving the ``with`` block on an exception) deletes everything.

    Parameters
    ----------
    path : path-like
        Final ``.npz`` path.
    members : dict
        ``name -> (shape, dtype)``; axis 0 is filled by successive :meth:`append` calls. A
        leading size of ``None`` means "as many rows as are appended" (a stream of unknown
        length); a number is checked. Small members of no row axis (a 0-d name) are given
        whole with :meth:`put`.
    compresslevel : int
        DEFLATE level, 1 (fast, the datasets) to 9.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        members: dict[str, tuple[tuple[int | None, ...], np.dtype]],
        compresslevel: int = 1,
    ):
        self.path = Path(path)
        self.compresslevel = int(compresslevel)
        if not self.path.parent.is_dir():
            raise SourceError(f"cannot write {self.path}: folder {self.path.parent} does not exist")
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        self._members: dict[str, dict] = {}
        self._whole: dict[str, Path] = {}
        try:
            for name, (shape, dtype) in members.items():
                dtype = np.dtype(dtype)
                fpath = self._tmpdir / f"{name}.rows"
                fh = fpath.open("wb")
                self._members[name] = {"shape": tuple(shape), "dtype": dtype, "file": fh, "path": fpath, "rows": 0}
        except OSError as exc:
            self.abort()
            raise SourceError(f"cannot write {self.path}: {exc}") from None

    def append(self, name: str, rows: np.ndarray) -> None:
        """Append ``rows`` (leading axis = rows of member ``name``)."""
        m = self._members[name]
        rows = np.ascontiguousarray(rows, dtype=m["dtype"])
        if rows.shape[1:] != m["shape"][1:]:
            raise ValueError(f"member {name}: rows of shape {rows.shape[1:]}, expected {m['shape'][1:]}")
        if m["shape"][0] is not None and m["rows"] + rows.shape[0] > m["shape"][0]:
            raise ValueError(f"member {name}: more than {m['shape'][0]} rows")
        try:
            m["file"].write(rows.tobytes())
        except OSError as exc:
            raise SourceError(f"cannot write {self.path}: {exc}") from None
        m["rows"] += rows.shape[0]

    def put(self, name: str, array: np.ndarray) -> None:
        """Member ``name`` given whole (a 0-d value, a small table), not row by row."""
        if name in self._members or name in self._whole:
            raise ValueError(f"member {name}: already declared or given")
        path = self._tmpdir / f"{name}.npy"
        try:
            np.save(path, np.asanyarray(array), allow_pickle=False)
        except OSError as exc:
            raise SourceError(f"cannot write {self.path}: {exc}") from None
        self._whole[name] = path

    def finish(self) -> Path:
        """Check completeness, zip, rename into place; returns the final path."""
        for name, m in self._members.items():
            if m["shape"][0] is not None and m["rows"] != m["shape"][0]:
                raise ValueError(f"member {name}: {m['rows']} of {m['shape'][0]} rows written")
        partial = self.path.with_name(f".{self.path.name}.partial")
        try:
            for m in self._members.values():
                m["file"].close()
            with zipfile.ZipFile(
                partial, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=self.compresslevel
            ) as zf:
                for name, m in self._members.items():
                    header = {"descr": np.lib.format.dtype_to_descr(m["dtype"]), "fortran_order": False,
                              "shape": (m["rows"], *m["shape"][1:])}  # fmt: skip
                    with m["path"].open("rb") as src, zf.open(f"{name}.npy", "w", force_zip64=True) as dst:
                        np.lib.format.write_array_header_2_0(dst, header)
                        shutil.copyfileobj(src, dst, 1 << 20)
                for name, path in self._whole.items():
                    zf.write(path, f"{name}.npy")
            os.replace(partial, self.path)
        except OSError as exc:
            partial.unlink(missing_ok=True)
            raise SourceError(f"cannot write {self.path}: {exc}") from None
        finally:
            self._cleanup()
        return self.path

    def abort(self) -> None:
        """Discard everything written so far."""
        for m in self._members.values():
            m["file"].close()
        self._cleanup()

    def _cleanup(self) -> None:
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> NpzStreamWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()


def dataset_members(n: int | None) -> dict[str, tuple[tuple[int | None, ...], np.dtype]]:
    """The required members of an ``n``-frame dataset file (``None``: as many as are written)."""
    h, w = FRAME_SHAPE
    return {
        "frames": ((n, h, w), np.dtype(np.uint8)),
        "masks": ((n, h, w), np.dtype(np.uint8)),
        "volunteer": ((n,), np.dtype(np.int32)),
        "labeled": ((n,), np.dtype(bool)),
        "centroid_px": ((n, 2), np.dtype(np.float32)),
        "condition": ((n,), np.dtype(np.uint8)),
    }


def progress_bar(total: int, enabled: bool, desc: str):
    """A tqdm bar over frames on stderr (disabled: a no-op)."""
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, desc=desc, unit="frame", leave=False, mininterval=0.5)


# --------------------------------------------------------------------------- simulation
def session_states(sim: ForearmSimulator, n_frames: int, seed: int) -> Iterator[tuple[ScanState, Condition]]:
    """The scan session of one simulated volunteer: ``n_frames`` states and their conditions.

    Like a real session: the probe sits roughly over the vein and drifts a little
    (lateral, along the arm, yaw), pressure and gain drift; some frames are compressed,
    collapsed, in partial contact or lifted off (all-black), as in the paper's data.
    """
    v = sim.volunteer
    rng = np.random.default_rng([seed & 0xFFFFFFFF, v.index & 0xFFFFFFFF, 0x5E55])
    lateral = v.vein_x_mm + rng.normal(0.0, 1.5)
    along = rng.uniform(-20.0, 20.0)
    yaw = rng.normal(0.0, 6.0)
    gain = 0.0
    half = sim.probe.width_mm / 2
    edge_sag = float(np.max(sim.skin_sag_mm(np.array([lateral - half, lateral + half]))))
    # Make the course follow the vein a bit: the operator re-centres it.
    for i in range(n_frames):
        lateral += rng.normal(0.0, 0.25)
        course_x = sim.vein_course(along)[0]
        lateral += 0.2 * (course_x - lateral)
        along += rng.normal(0.0, 0.4)
        yaw = float(np.clip(yaw + rng.normal(0.0, 1.0), -25.0, 25.0))
        gain = float(np.clip(gain + rng.normal(0.0, 0.4), -4.0, 4.0))
        u = rng.random()
        gel = 0.6
        if u < 0.06:
            cond, ind, gel = Condition.AIR_GAP, rng.uniform(-2.5, -0.7), 0.3
        elif u < 0.12:
            # Light touch: the centre couples, the sides of the flat face miss the curved arm.
            cond, gel = Condition.PARTIAL_CONTACT, rng.uniform(0.0, 0.15)
            ind = rng.uniform(-0.8 * gel, max(0.3 * edge_sag - gel, 0.0))
            if edge_sag < 0.3:  # a flat arm: light touch couples everywhere or nowhere
                cond, ind = Condition.AIR_GAP, -gel - 0.5
        elif u < 0.27:
            cond, ind = Condition.COMPRESSED, rng.uniform(0.45, 0.85) * v.vein_collapse_mm
        elif u < 0.34:
            cond, ind = Condition.COLLAPSED, rng.uniform(1.02, 1.5) * v.vein_collapse_mm
        else:
            cond, ind = Condition.NOMINAL, rng.uniform(0.05, 0.3) * v.vein_collapse_mm
        pose = ProbePose(indentation_mm=float(ind), lateral_mm=float(lateral), along_mm=float(along), yaw_deg=yaw)
        yield (
            ScanState(
                pose=pose, frame_index=i, time_s=i * 0.37, gel_mm=float(gel), gain_offset_db=gain, decorrelation=0.3
            ),
            cond,
        )


def simulate_dataset(
    out: str | os.PathLike,
    volunteers: int = 40,
    frames: int = 30,
    labeled: int = 10,
    seed: int = 0,
    progress: bool = True,
    probe: ProbeGeometry | None = None,
    min_lumen_mm: float = 0.0,
    population: str = "forearm",
) -> Path:
    """Simulate a dataset and stream it to ``out`` (``.npz``; see the module docstring).

    Parameters
    ----------
    out : path-like
        Output file; written under a temporary name and renamed when complete.
    volunteers, frames : int
        Volunteers and frames per volunteer (>= 1 each).
    labeled : int
        The first ``labeled`` volunteers are labeled (0 <= labeled <= volunteers).
    seed : int
        Population seed; the same arguments give a byte-identical ``frames`` member.
    progress : bool
        Show a tqdm progress bar on stderr.
    min_lumen_mm : float
        Thinnest open lumen labeled as a vein, mm (``ForearmSimulator``; default 0: what
        the probe resolves); the frames do not depend on it.
    population : str
        Where the volunteers come from (:data:`app.imaging.anatomy.POPULATIONS`): "forearm"
        (default) or "flat-deep" (flat, deep, dim veins: the hard case).

    Raises
    ------
    SourceError
        If the output cannot be written.
    ValueError
        On impossible counts or a negative ``min_lumen_mm``.
    """
    if not (math.isfinite(min_lumen_mm) and min_lumen_mm >= 0):
        raise ValueError(f"min_lumen_mm must be a number >= 0, got {min_lumen_mm!r}")
    if population not in POPULATIONS:
        raise ValueError(f"unknown population {population!r}; choose one of {', '.join(POPULATIONS)}")
    if volunteers < 1 or frames < 1:
        raise ValueError(f"need at least 1 volunteer and 1 frame, got {volunteers} x {frames}")
    if not 0 <= labeled <= volunteers:
        raise ValueError(f"labeled volunteers {labeled} must be within 0-{volunteers}")
    n = volunteers * frames
    members = dataset_members(n)
    members["condition_names"] = ((len(Condition),), np.dtype("<U16"))
    members["volunteer_names"] = ((volunteers,), np.dtype("<U16"))
    h, w = FRAME_SHAPE
    probe = probe if probe is not None else ProbeGeometry.load()
    with NpzStreamWriter(out, members) as writer, progress_bar(n, progress, "simulate") as bar:
        writer.append("condition_names", np.array([c.name.lower() for c in Condition]))
        writer.append("volunteer_names", np.array([f"sim-{i}" for i in range(volunteers)]))
        for vi in range(volunteers):
            sim = ForearmSimulator(POPULATIONS[population](seed, vi), probe, min_lumen_mm=min_lumen_mm)
            imgs = np.empty((frames, h, w), np.uint8)
            masks = np.empty((frames, h, w), np.uint8)
            cents = np.full((frames, 2), np.nan, np.float32)
            conds = np.empty(frames, np.uint8)
            for fi, (state, cond) in enumerate(session_states(sim, frames, seed)):
                f = sim.render(state)
                imgs[fi], masks[fi], conds[fi] = f.image, f.mask, int(cond)
                if f.centroid_px is not None:
                    cents[fi] = f.centroid_px
            writer.append("frames", imgs)
            writer.append("masks", masks)
            writer.append("volunteer", np.full(frames, vi, np.int32))
            writer.append("labeled", np.full(frames, vi < labeled, bool))
            writer.append("centroid_px", cents)
            writer.append("condition", conds)
            bar.update(frames)
        return writer.finish()


# --------------------------------------------------------------------------- import
#: Image files read by ``import_folder`` (one image each; PNG is the documented layout).
IMPORT_EXTENSIONS = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".pgm")
#: Files of several frames, imported frame by frame through the frame sources (a multi-page
#: TIFF too): DICOM loops, MATLAB and HDF5 files, MetaImage / NRRD sequences, NIfTI files.
STACK_EXTENSIONS = (*DICOM_EXTENSIONS, ".mat", *HDF5_EXTENSIONS, *SEQUENCE_EXTENSIONS, *NIFTI_SUFFIXES)


def _is_bare_dicom(path: Path) -> bool:
    """A scanner's export file: no name suffix (``IM_0001``), the DICOM marker; not the export's index."""
    return not path.suffix and path.name.upper() != "DICOMDIR" and not path.name.startswith(".") and is_dicom(path)


def _is_stack(path: Path) -> bool:
    if _is_bare_dicom(path):
        return True
    suffix = split_name(path)[1].lower()
    if suffix in (".tif", ".tiff"):
        try:
            return cv2.imcount(str(path)) > 1
        except cv2.error:
            return False  # not a readable TIFF: _read_image names it
    return suffix in STACK_EXTENSIONS


def _stack_frames(
    path: Path,
    bar,
    mask_label: int | None = None,
    envelope_db: float | None = None,
    rf: bool = False,
    roi: tuple[int, int, int, int] | None = None,
) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
    """``(frame, mask | None)`` for each frame of a multi-frame file, 70 x 70, opened once.

    The file counted as one frame in ``bar``'s total until now; its length is added on open.
    A damaged frame (NaN pixels, a status other than OK) stops the import, naming it, as a
    damaged image file does: a dataset never holds a frame that was not what the file says.
    """
    from app.imaging.sources import open_source

    count = 0
    options = {"mask_label": mask_label, "envelope_db": envelope_db, "rf": rf, "roi": roi}
    with open_source(path, fps=0, keep_doubtful=True, **options) as src:
        n = src.length
        if not isinstance(n, int) or n < 1:
            raise SourceError(f"{path}: holds no frames")
        bar.total += n - 1
        bar.refresh()
        for frame in src:
            if frame.meta.get("doubtful"):
                raise SourceError(
                    f"{path}: frame {frame.index} is damaged ({frame.meta['doubtful']}); fix or remove it"
                )
            count += 1
            yield frame.image, (None if frame.truth is None else frame.truth.mask.astype(np.uint8))
    if count != n:
        raise SourceError(f"{path}: gave {count} frames, its header says {n}")


def _read_image(
    path: Path,
    mask: bool,
    intensity: IntensityMap | None = None,
    mask_label: int | None = None,
    roi: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """One frame (0-255 grey, 70x70) or mask ({0, 1}) from an image file, cut to ``roi``
    (x0, y0, x1, y1) first when given (a mask already of the region's size is kept).

    Frames wider than 8 bits go through ``intensity``, the mapping the frame sources use
    (a 12-bit frame in a 16-bit PNG has full scale 4095), shared over the import so that
    brightness does not change from file to file.
    """
    data = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if data is None:
        raise SourceError(f"{path}: not a readable image (corrupt or truncated); fix or remove the file")
    if roi is not None and not (mask and data.shape[:2] == (roi[3] - roi[1], roi[2] - roi[0])):  # not drawn on the cut
        data = cut_to_roi(str(path), data, roi, "mask" if mask else "image")
    if data.ndim == 3:
        if data.shape[2] == 4:
            data = cv2.cvtColor(data, cv2.COLOR_BGRA2GRAY)
        elif data.shape[2] == 3:
            data = cv2.cvtColor(data, cv2.COLOR_BGR2GRAY)
        else:
            data = data[..., 0]
    if mask:
        data = binarize_mask(data, mask_label)
    elif data.dtype != np.uint8 or (intensity is not None and intensity.envelope_db is not None):
        if not (np.issubdtype(data.dtype, np.integer) or np.issubdtype(data.dtype, np.floating)):
            raise SourceError(f"{path}: unsupported pixel type {data.dtype}; save as an 8- or 16-bit image")
        if not np.isfinite(data).all():
            raise SourceError(f"{path}: NaN or inf pixels; fix or remove the file")
        data, _ = (intensity or IntensityMap())(data)
        data = np.clip(np.rint(data), 0, 255).astype(np.uint8)
    if data.shape != FRAME_SHAPE:
        log.info("%s: resized from %dx%d to %dx%d", path, data.shape[1], data.shape[0], FRAME_SHAPE[1], FRAME_SHAPE[0])
        interp = cv2.INTER_NEAREST if mask else (cv2.INTER_AREA if data.shape[0] > FRAME_SHAPE[0] else cv2.INTER_LINEAR)
        data = cv2.resize(data, (FRAME_SHAPE[1], FRAME_SHAPE[0]), interpolation=interp)
    return data


def scan_folder(root: str | os.PathLike) -> list[tuple[str, Path, Path | None]]:
    """``(volunteer, frame.png, mask.png | None)`` for every frame under ``root/VOLUNTEER/``.

    Raises
    ------
    SourceError
        If ``root`` is not a folder or holds no frames, or a mask has no frame.
    """
    root = Path(root)
    if not root.is_dir():
        raise SourceError(f"{root}: not a folder; expected VOLUNTEER/NAME.png [+ NAME_mask.png]")
    items: list[tuple[str, Path, Path | None]] = []
    kinds = IMPORT_EXTENSIONS + STACK_EXTENSIONS
    for vdir in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        images = sorted(p for p in vdir.iterdir()
                        if p.is_file() and (split_name(p)[1].lower() in kinds or _is_bare_dicom(p)))  # fmt: skip
        bases = {p: mask_base(p) for p in images}  # NAME_mask.png, or NAME_gt.png beside NAME
        frames = [p for p in images if bases[p] is None]
        masks = {base: p for p, base in bases.items() if base is not None}
        names = {split_name(p)[0] for p in frames}
        orphans = sorted(set(masks) - names)
        if orphans:
            raise SourceError(f"{vdir}: mask(s) without a frame: {[masks[o].name for o in orphans]}")
        items.extend((vdir.name, p, masks.get(split_name(p)[0])) for p in frames)
    if not items:
        raise SourceError(f"{root}: no frames found; expected VOLUNTEER/NAME.png [+ NAME_mask.png]")
    return items


def import_folder(
    root: str | os.PathLike,
    out: str | os.PathLike,
    progress: bool = True,
    mask_label: int | None = None,
    envelope_db: float | None = None,
    rf: bool = False,
    roi: object = None,
) -> Path:
    """Convert a folder of real frames into the dataset layout.

    ``root/VOLUNTEER/NAME.png`` are frames, ``root/VOLUNTEER/NAME_mask.png`` optional
    masks (``NAME_gt.png``, ``NAME_label.png``, ... beside ``NAME.png`` too; vein as
    :func:`~app.imaging.sources.binarize_mask` reads it: any label, half the top of a soft drawing). A frame with a mask is labeled. Colour is
    converted to grey; other sizes are resized to 70x70 (logged). ``condition`` is 255.
    ``mask_label``: the vein's value where the masks are label maps of several structures
    (1 vein, 2 artery, ...); by default every non-zero label is vein, and a first mask with
    several labels is logged. ``envelope_db``: the frames are linear envelope amplitudes,
    log-compressed with this dynamic range in dB (:class:`~app.imaging.intensity.IntensityMap`);
    ``rf``: they are RF samples, one scan line a column, whose envelope is taken first.
    ``roi`` (x0, y0, x1, y1 pixels, or ``"x0,y0,x1,y1"``): keep only that region of every frame
    and of its mask (the picture of a grabbed scanner screen; a multi-frame file's own region
    first, as its frame source cuts it).

    A file of several frames in a volunteer's folder (a multi-page TIFF, a DICOM loop, a
    ``.mat``, a MetaImage / NRRD sequence, a NIfTI file) gives all its frames, in order, with the masks its
    frame source finds (``NAME_mask.tif`` pages, ``masks`` in the file, ...).

    Raises
    ------
    SourceError
        On a corrupt PNG (naming the file), an empty folder or an unwritable output;
        nothing is left at ``out`` then.
    """
    mask_label = check_mask_label(str(root), mask_label)
    roi = check_roi(str(root), roi)
    try:
        intensity = IntensityMap(envelope_db, rf=rf)
    except ValueError as exc:
        raise SourceError(f"{root}: {exc}") from None
    items = scan_folder(root)
    vnames = sorted({v for v, _, _ in items})
    vid = {name: i for i, name in enumerate(vnames)}
    stacks = {fpath for _, fpath, _ in items if _is_stack(fpath)}
    members = dataset_members(None)  # a multi-frame file's length is known once it is open
    width = max(len(s) for s in vnames)
    members["condition_names"] = ((len(Condition),), np.dtype("<U16"))
    members["volunteer_names"] = ((len(vnames),), np.dtype(f"<U{width}"))
    empty = np.zeros(FRAME_SHAPE, np.uint8)
    with NpzStreamWriter(out, members) as writer, progress_bar(len(items), progress, "import") as bar:
        writer.append("condition_names", np.array([c.name.lower() for c in Condition]))
        writer.append("volunteer_names", np.array(vnames))
        labels = LabelWatch()  # among the first mask images
        for vname, fpath, mpath in items:
            if fpath in stacks:
                pairs = _stack_frames(fpath, bar, mask_label, envelope_db, rf, roi)
            else:
                mask = None
                if mpath is not None:
                    if mask_label is None and labels.several(cv2.imread(str(mpath), cv2.IMREAD_UNCHANGED)):
                        log.warning("%s: masks hold labels %s; all are counted as vein (--mask-label N takes "
                                    "only the vein's label N)", root, labels.seen)  # fmt: skip
                    mask = _read_image(mpath, mask=True, mask_label=mask_label, roi=roi)
                pairs = iter([(_read_image(fpath, mask=False, intensity=intensity, roi=roi), mask)])
            for frame, mask in pairs:
                writer.append("frames", frame[None])
                writer.append("masks", (empty if mask is None else mask)[None])
                writer.append("volunteer", np.array([vid[vname]], np.int32))
                writer.append("labeled", np.array([mask is not None]))
                writer.append("centroid_px", mask_centroids((empty if mask is None else mask)[None]))
                writer.append("condition", np.array([CONDITION_UNKNOWN], np.uint8))
                bar.update(1)
        return writer.finish()


# --------------------------------------------------------------------------- loading
def load_dataset(path: str | os.PathLike) -> Dataset:
    """Load and validate a dataset file.

    Raises
    ------
    SourceError
        If the file is missing, not an npz, truncated or corrupt, lacks a member, or a
        member has the wrong dtype/shape or masks outside {0, 1}; the message names the
        file and the problem.
    """
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"{path}: dataset file not found")
    arrays: dict[str, np.ndarray] = {}
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [m for m in _REQUIRED if m not in npz.files]
            if missing:
                raise SourceError(f"{path}: not a dataset, missing member(s) {missing} (has {sorted(npz.files)})")
            for name in npz.files:
                arrays[name] = npz[name]
    except SourceError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, ValueError, OSError, KeyError) as exc:
        raise SourceError(f"{path}: corrupt or truncated dataset ({type(exc).__name__}: {exc}); re-create it") from None

    frames, masks = arrays["frames"], arrays["masks"]
    n = frames.shape[0] if frames.ndim == 3 else -1
    if frames.dtype != np.uint8 or frames.shape[1:] != FRAME_SHAPE or frames.ndim != 3:
        raise SourceError(f"{path}: frames must be uint8 (N, 70, 70), got {frames.dtype} {frames.shape}")
    if masks.dtype != np.uint8 or masks.shape != frames.shape:
        raise SourceError(f"{path}: masks must be uint8 {frames.shape}, got {masks.dtype} {masks.shape}")
    if n and int(masks.max(initial=0)) > 1:
        raise SourceError(f"{path}: masks must be 0/1, found value {int(masks.max())}")
    vol = arrays["volunteer"]
    if vol.shape != (n,) or not np.issubdtype(vol.dtype, np.integer):
        raise SourceError(f"{path}: volunteer must be integer ({n},), got {vol.dtype} {vol.shape}")
    lab = arrays["labeled"]
    if lab.shape != (n,) or lab.dtype != bool:
        raise SourceError(f"{path}: labeled must be bool ({n},), got {lab.dtype} {lab.shape}")
    cent = arrays.get("centroid_px")
    if cent is None:
        cent = mask_centroids(masks)
    elif cent.shape != (n, 2) or not np.issubdtype(cent.dtype, np.floating):
        raise SourceError(f"{path}: centroid_px must be float (N, 2), got {cent.dtype} {cent.shape}")
    cond = arrays.get("condition", np.full(n, CONDITION_UNKNOWN, np.uint8))
    if cond.shape != (n,):
        raise SourceError(f"{path}: condition must be ({n},), got {cond.shape}")
    cnames = tuple(str(s) for s in arrays.get("condition_names", np.array([c.name.lower() for c in Condition])))
    vnames = arrays.get("volunteer_names")
    vnames_t = tuple(str(s) for s in vnames) if vnames is not None else tuple(str(i) for i in np.unique(vol))
    return Dataset(
        frames=frames,
        masks=masks,
        volunteer=vol.astype(np.int32, copy=False),
        labeled=lab,
        centroid_px=cent.astype(np.float32, copy=False),
        condition=cond.astype(np.uint8, copy=False),
        condition_names=cnames,
        volunteer_names=vnames_t,
        path=str(path),
    )

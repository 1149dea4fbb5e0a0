"""Inference engine: frame -> vein mask, centroid, confidence, verdict.

``Segmenter`` loads the shipped weights (or ``weights=``), picks the fastest CPU back-end
that agrees with eager fp32 (:mod:`app.segmentation.runtime`), and turns each frame into
a :class:`SegmentationResult`:

1. **preprocess** - colour -> grey (one note per Segmenter), then exactly the training
   transform (:func:`app.segmentation.augment.resize_frames`: /255, the file's field of
   view - the whole frame (the paper) or its centre at the scanner's scale, see
   :func:`~app.segmentation.augment.view_window` - bilinear anti-aliased resize to 64 x 64;
   per frame the same linear map as two matrix products,
   :func:`~app.segmentation.augment.resize_frame`); a frame whose speckle is far finer
   than the simulator's is then smoothed to its grain, its grey levels moved to the
   simulator's median (:mod:`app.segmentation.grain`);
2. **network** -> vein probability at 64 x 64;
3. **post-process** (:func:`app.segmentation.postprocess.postprocess`: binarize, opening,
   closing, largest component, the file's presence threshold, mean-pixel centroid,
   confidence/reject) on the
   probabilities upsampled to the frame's own size, for frames up to 128 px a side; where
   that finds no vein, and for larger frames, at 64 x 64, with the mask resampled to the
   frame and the centroid mapped through pixel centres, ``x_in = (x_64 + 0.5) * W / 64 - 0.5``.

A frame whose pixel spacing is given and whose field is well beyond or short of the trained
24 x 14.4 mm is instead segmented at the trained scale, in overlapping windows or one padded
window (:mod:`app.segmentation.tiling`); the post-processing then runs once on the merged map.

A frame with NaN/inf pixels, a constant frame (all black, all white, a frozen link) or an
empty array never reaches the network: the result is "no vein", confidence 0,
``accepted=False``, so nothing downstream moves on it.

When the weights file holds a teacher and a student and ``uncertainty=True``, both run
and ``|p_T - p_S|`` is returned as an uncertainty map (input size) and lowers the
confidence where they disagree.

Views observe a Segmenter with :meth:`Segmenter.subscribe` (called with every result) and
:meth:`Segmenter.snapshot`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from app.errors import SegmentationError, SourceError, WeightsError
from app.imaging.intensity import IntensityMap
from app.imaging.sources import spacing_disagreement
from app.observe import Listeners
from app.paths import resource
from app.segmentation import engines
from app.segmentation.grain import match_grain
from app.segmentation.postprocess import (
    DEFAULT_CONFIG,
    PostprocessConfig,
    Verdict,
    centroid_px,
    contact_fraction,
    largest_component,
    postprocess,
)
from app.segmentation.startup import EngineStart, StartProgress
from app.segmentation.tiling import TilePlan, merge, plan_tiles

log = logging.getLogger(__name__)

#: Network input side, in pixels (Table I); duplicated from ``model`` to keep this import light.
NET_SIZE_PX = 64
#: Size of the scanner's frames (rows, cols); they are resized without a note.
FRAME_SHAPE = (70, 70)
#: Frames (N) simulated for int8 calibration and for the back-end agreement probe. With
#: the 09:43 shipped weights, 96 frames moved the validation DSC by -0.0026 against eager
#: fp32, 48 frames by -0.0058 (data/sim_val_s11.npz, 300 frames).
CALIBRATION_FRAMES = 96
#: Seed of the simulated calibration volunteers (kept apart from training / test seeds).
CALIBRATION_SEED = 918_273
#: The default calibration frames, ``simulated_calibration_frames()`` written once and
#: shipped (``tests/segmentation/test_calibration_shipped.py --write``): every machine then
#: quantises from the same frames (the simulator's floats, and so a few grey levels, differ
#: between CPUs), and a launch need not run the simulator (~3 s and ~60 MB resident).
CALIBRATION_FILE = resource("models", "calibration_frames.npz")


@dataclass(frozen=True, slots=True)
class SegmentationResult:
    """Segmentation of one frame.

    Attributes
    ----------
    mask : ndarray, shape (H, W), uint8 in {0, 1}
        Kept vein component at the **input** frame size (zeros when no vein).
    probability : ndarray, shape (H, W), float32 in [0, 1]
        Vein probability resampled to the input size (zeros for an invalid frame).
    centroid_px : tuple[float, float] | None
        Vein centroid (x = column, y = row) in input pixels, ``None`` when no vein.
    confidence : float
        In [0, 1]; 0 for no vein or invalid input.
    accepted : bool
        The robot may act on this mask (see :mod:`app.segmentation.postprocess`).
    verdict : Verdict
        Why it was accepted or rejected; ``reason`` is its string value.
    uncertainty : ndarray, shape (H, W), float32 | None
        ``|p_teacher - p_student|`` at the input size, when both models ran.
    timings_ms : dict[str, float]
        ``preprocess``, ``network``, ``postprocess``, ``total`` wall times, in ms.
    notes : tuple[str, ...]
        Conversions applied to this frame (colour -> grey, resize) or why it is invalid.
    scores : dict[str, float]
        The confidence's components (margin, concentration, agreement, area_fraction).
    """

    mask: np.ndarray
    probability: np.ndarray
    centroid_px: tuple[float, float] | None
    confidence: float
    accepted: bool
    verdict: Verdict
    uncertainty: np.ndarray | None = None
    timings_ms: dict = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    scores: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mask.ndim != 2 or self.mask.dtype != np.uint8:
            raise ValueError(f"mask must be (H, W) uint8, got {self.mask.shape} {self.mask.dtype}")
        if self.probability.shape != self.mask.shape:
            raise ValueError(f"probability shape {self.probability.shape} differs from mask {self.mask.shape}")
        if self.uncertainty is not None and self.uncertainty.shape != self.mask.shape:
            raise ValueError(f"uncertainty shape {self.uncertainty.shape} differs from mask {self.mask.shape}")
        if not (0.0 <= self.confidence <= 1.0):
            raise ValueError(f"confidence must lie in [0, 1], got {self.confidence!r}")
        if self.accepted and (self.centroid_px is None or self.verdict is not Verdict.ACCEPTED):
            raise ValueError("an accepted result needs a centroid and the ACCEPTED verdict")

    @property
    def reason(self) -> str:
        return self.verdict.value

    @property
    def has_vein(self) -> bool:
        return self.centroid_px is not None


@dataclass(frozen=True, slots=True)
class SegmenterStatus:
    """Snapshot of a :class:`Segmenter`, for views and logs."""

    backend: str
    weights: str
    roles: tuple[str, ...]
    frames: int
    accepted: int
    mean_total_ms: float
    last: SegmentationResult | None


def to_grey(image: np.ndarray) -> tuple[np.ndarray, str | None]:
    """A 2-D grey image from ``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` (RGB) or ``(H, W, 4)`` (RGBA).

    A leading axis of length 1 (``(1, H, W)``) is dropped and channel-first colour
    (``(3, H, W)`` with ``W > 4``) is read as ``(H, W, 3)``, as the frame sources do.

    Returns
    -------
    grey : ndarray, shape (H, W), float32 on the 0-255 scale of the input dtype
    note : str | None
        What was converted, or ``None``.

    Raises
    ------
    SegmentationError
        If the array is not an image of one of these shapes, or not numeric.
    """
    a = np.asarray(image)
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise SegmentationError(f"frame must be a numeric image, got dtype {a.dtype}")
    while a.ndim > 2 and a.shape[0] == 1:  # (1, H, W), (1, H, W, 3): one frame in a batch axis
        a = a[0]
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim == 3 and a.shape[0] in (3, 4) and a.shape[2] > 4:  # channel-first colour
        a = np.moveaxis(a, 0, -1)
    if a.ndim == 2:
        return a.astype(np.float32, copy=False), None
    if a.ndim == 3 and a.shape[2] in (3, 4):
        rgb = a[:, :, :3].astype(np.float32)
        # ITU-R BT.601 luma, the weights cv2.COLOR_RGB2GRAY uses.
        grey = rgb[:, :, 0] * 0.299 + rgb[:, :, 1] * 0.587 + rgb[:, :, 2] * 0.114
        return grey, f"colour frame {a.shape} converted to grey (BT.601 luma)"
    raise SegmentationError(
        f"frame must be (H, W) grey or (H, W, 3|4) colour, got shape {a.shape}; pass one frame at a time"
    )


#: Frames up to this side are post-processed at their own size (see ``segment``); larger
#: ones at their size scaled down to fit it (the chain's kernels are sized for 64-128 px
#: frames), the kept vein's boundary then redrawn along the probabilities at the frame's
#: size (``_refine_boundary``).
DELINEATE_MAX_SIDE_PX = 2 * NET_SIZE_PX


def delineation_shape(shape_hw: tuple[int, int]) -> tuple[int, int]:
    """The grid the post-processing chain runs on for a frame of ``shape_hw``."""
    h, w = shape_hw
    scale = min(1.0, DELINEATE_MAX_SIDE_PX / max(h, w))
    return max(1, round(h * scale)), max(1, round(w * scale))


def _map_centroid(
    c: tuple[float, float], shape_hw: tuple[int, int], from_hw: tuple[int, int] = (NET_SIZE_PX, NET_SIZE_PX)
) -> tuple[float, float]:
    (h, w), (h0, w0) = shape_hw, from_hw
    return ((c[0] + 0.5) * w / w0 - 0.5, (c[1] + 0.5) * h / h0 - 0.5)


def _to_input_size(a: np.ndarray, shape_hw: tuple[int, int]) -> np.ndarray:
    h, w = shape_hw
    if a.shape == (h, w):
        return a.astype(np.float32, copy=True)
    return cv2.resize(a.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)


def _mask_to_input_size(coarse: np.ndarray, shape_hw: tuple[int, int]) -> np.ndarray:
    h, w = shape_hw
    if coarse.shape == (h, w):
        return coarse.copy()
    mask = (_to_input_size(coarse, shape_hw) >= 0.5).astype(np.uint8)
    if not mask.any() and coarse.any():  # a sliver thinner than an input pixel: keep it visible
        mask = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_NEAREST)
    return mask


def _refine_boundary(mask: np.ndarray, prob: np.ndarray, threshold: float, grid_px: int = NET_SIZE_PX) -> np.ndarray:
    """A large frame's mask redrawn along its upsampled probabilities.

    The chain chose the vein on a coarser grid (longest side ``grid_px``); near that choice
    (one grid pixel around it) the boundary follows ``prob >= threshold`` at the frame's
    size instead of the resampled staircase. Falls back to ``mask`` where nothing is left.
    """
    h, w = mask.shape
    r = max(1, math.ceil(max(h, w) / grid_px))
    near = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    fine = largest_component(((prob >= threshold) & (near > 0)).astype(np.uint8))
    return fine if fine.any() else mask


def _back_to_input(
    mask: np.ndarray, centroid, prob: np.ndarray, shape: tuple[int, int], work: tuple[int, int], threshold: float
) -> tuple[np.ndarray, tuple[float, float] | None]:
    """A mask and centroid found on the ``work`` grid, at the frame's ``shape`` (a large frame's
    boundary redrawn along its probabilities ``prob``)."""
    if work == shape:
        return mask, centroid
    mask = _mask_to_input_size(mask, shape)
    if centroid is not None and max(shape) > DELINEATE_MAX_SIDE_PX:
        mask = _refine_boundary(mask, prob, threshold, max(work))
        return mask, centroid_px(mask)
    return mask, None if centroid is None else _map_centroid(centroid, shape, work)


def simulated_calibration_frames(n: int = CALIBRATION_FRAMES, seed: int = CALIBRATION_SEED) -> np.ndarray:
    """``n`` simulated forearm frames (N, 70, 70) uint8 for int8 calibration.

    Poses sweep the probe indentation and the lateral offset around the vein, so the
    activation ranges see veins of every size, collapsed veins and air gaps.

    Raises
    ------
    SegmentationError
        If the simulator cannot run.
    """
    try:
        from app.imaging.anatomy import Volunteer
        from app.imaging.simulator import ForearmSimulator, ProbePose, ScanState
    except ImportError as exc:  # pragma: no cover - the simulator ships with the app
        raise SegmentationError(f"the forearm simulator is not available for calibration: {exc}") from None
    rng = np.random.default_rng(seed)
    per_volunteer = 8
    frames = []
    for i in range(math.ceil(n / per_volunteer)):
        sim = ForearmSimulator(Volunteer.sample(seed=seed, index=i))
        for _ in range(per_volunteer):
            pose = ProbePose(
                indentation_mm=float(rng.uniform(0.0, 4.0)),
                lateral_mm=float(sim.volunteer.vein_x_mm + rng.uniform(-6.0, 6.0)),
            )
            frames.append(sim.render(ScanState(pose=pose)).image)
    return np.stack(frames[:n]).astype(np.uint8)


def default_calibration_frames() -> np.ndarray:
    """The shipped calibration frames (:data:`CALIBRATION_FILE`), (N, 70, 70) uint8.

    A missing or unreadable file is logged and the same frames are simulated instead.
    """
    try:
        with np.load(CALIBRATION_FILE, allow_pickle=False) as data:
            frames = np.asarray(data["frames"])
        if frames.ndim != 3 or frames.dtype != np.uint8 or frames.shape[0] < 1:
            raise ValueError(f"'frames' is {frames.dtype} {frames.shape}, expected (N, H, W) uint8")
        return frames
    except (OSError, KeyError, ValueError) as exc:
        log.warning("calibration frames %s unusable (%s); simulating them", CALIBRATION_FILE, exc)
        return simulated_calibration_frames()


def file_config(info: dict, path: object = "weights") -> PostprocessConfig:
    """:data:`DEFAULT_CONFIG` with a weights file's validated post-processing values.

    Raises
    ------
    WeightsError
        If the file's ``info["postprocess"]`` is not a mapping of known, valid fields.
    """
    values = info.get("postprocess", {})
    known = {f.name for f in dataclasses.fields(PostprocessConfig)}
    if not isinstance(values, dict) or not set(values) <= known:
        raise WeightsError(f"{path}: info postprocess must map fields of PostprocessConfig, got {values!r}")
    try:
        return dataclasses.replace(DEFAULT_CONFIG, **values)
    except (TypeError, ValueError) as exc:
        raise WeightsError(f"{path}: info postprocess is invalid: {exc}") from None


def _window_hw(window: tuple[slice, slice]) -> tuple[int, int]:
    return window[0].stop - window[0].start, window[1].stop - window[1].start


def _place(a: np.ndarray, window: tuple[slice, slice], shape_hw: tuple[int, int]) -> np.ndarray:
    """A map of the network's field of view into a frame of ``shape_hw``, 0 outside the window."""
    out = np.zeros(shape_hw, a.dtype)
    out[window] = a
    return out


class Segmenter:
    """Vein segmentation of single frames or a stream.

    Parameters
    ----------
    weights : str or Path, optional
        Weights file (safetensors, :mod:`app.segmentation.weights`), or ``"default"`` /
        ``"simulator"`` for the shipped files (:data:`~app.segmentation.weights.SHIPPED_WEIGHTS`);
        default: the shipped ``resources/models/venibot_semi_resnext_unet.safetensors``.
    backend : str
        ``"auto"`` (fastest working, see :data:`app.segmentation.runtime.FALLBACK_CHAIN`) or
        one of ``onnx-int8``, ``onnx-fp32``, ``torch-bf16``, ``torch-fp32``.
    role : str, optional
        Which model of the file segments (default: the file's primary role).
    uncertainty : bool
        Also run the other of teacher/student and report their disagreement (doubles the
        network time). Ignored, with a log line, when the file has one model.
    config : PostprocessConfig, optional
        Post-processing and reject thresholds; default :data:`DEFAULT_CONFIG` with the
        values the weights file was validated with (its ``info["postprocess"]``, e.g.
        ``presence_threshold``) in place.
    field_of_view : str, optional
        What of each frame the network sees (:data:`app.segmentation.augment.FIELDS_OF_VIEW`);
        default: the file's ``info["field_of_view"]``, else ``"full"`` (the paper's resize).
    calibration_frames : ndarray, shape (N, H, W), optional
        Frames for int8 calibration; default: the shipped ones
        (:func:`default_calibration_frames`).
    cache_dir : str or Path, optional
        Cache of quantised models and of the warm-start records
        (:mod:`app.segmentation.engines`; default ``~/.cache/venibot``). A start that finds
        its file's verification and its validated engine there opens them without torch
        (``warm_start`` is then True).
    threads : int, optional
        Torch intra-op threads (default: torch's own choice); with it the engines use
        ``threads`` and one thread.
    grain_matching : bool
        Smooth frames whose speckle is much finer than the simulator's, and move their grey
        levels to its median, before the network (:mod:`app.segmentation.grain`; default
        on). Frames like the training frames pass untouched either way.
    on_start : callable, optional
        ``on_start(progress)`` with a :class:`~app.segmentation.startup.StartProgress` at
        each step of the start-up (:data:`~app.segmentation.startup.START_STAGES`), on the
        constructing thread; a first start builds and validates the engine, which takes tens
        of seconds on two cores. A failing callback is logged, never raised.

    Raises
    ------
    WeightsError
        If the weights file is missing, tampered with or of another architecture.
    SegmentationError
        If the requested back-end cannot run.
    """

    def __init__(
        self,
        weights: str | Path | None = None,
        *,
        backend: str = "auto",
        role: str | None = None,
        uncertainty: bool = False,
        config: PostprocessConfig | None = None,
        field_of_view: str | None = None,
        calibration_frames: np.ndarray | None = None,
        cache_dir: str | Path | None = None,
        threads: int | None = None,
        grain_matching: bool = True,
        on_start: Callable[[StartProgress], None] | None = None,
    ) -> None:
        from app.segmentation.view import resize_frame, view_window
        from app.segmentation.weights import resolve_weights

        t_start = time.perf_counter()
        starting: Listeners[StartProgress] = Listeners("segmenter start")
        if on_start is not None:
            starting.add(on_start)

        def report(stage: str, message: str) -> None:
            starting.notify(StartProgress(stage, message, time.perf_counter() - t_start))

        path = resolve_weights(weights)
        cache = Path(cache_dir) if cache_dir is not None else engines.default_cache_dir()
        raw_calibration = None
        if engines.needs_calibration(backend):
            raw = calibration_frames if calibration_frames is not None else default_calibration_frames()
            raw_calibration = np.asarray(raw, np.float32)
        start = EngineStart(
            path, backend, role, uncertainty, field_of_view, raw_calibration, threads, cache, report=report
        )
        report("open", f"opening {path.name}")
        opened = start.warm() or start.build_in_child() or start.build()
        info, view = opened.info, opened.field_of_view
        self.weights_path = str(path)
        self.weights_info = info
        self.role = opened.role
        self.field_of_view = view
        self.config = config if config is not None else file_config(info.info, path)
        self.grain_matching = bool(grain_matching)
        self._resize_one = functools.partial(resize_frame, view=view)  # the live path: numpy, no torch
        self._window = functools.partial(view_window, view=view, size_px=NET_SIZE_PX)
        self._lock = threading.Lock()
        self._listeners: Listeners[SegmentationResult] = Listeners("segmentation")
        self._notes_logged: set[str] = set()
        self._intensity = IntensityMap()
        self._frames = 0
        self._accepted = 0
        self._total_ms = 0.0
        self._last: SegmentationResult | None = None
        self._runner, self.backend = opened.runner, opened.backend
        self._partner, self.partner_role = opened.partner, opened.partner_role
        #: Whether the engines came from the cache without building (torch not needed).
        self.warm_start = opened.warm
        # Warm up: the first runs of a fresh ONNX Runtime session or oneDNN primitive are
        # several times slower; pay that here, not on the first live frame.
        warm = np.zeros((1, 1, NET_SIZE_PX, NET_SIZE_PX), np.float32)
        for _ in range(2):
            self._runner(warm)
            if self._partner is not None:
                self._partner(warm)
        log.info(
            "segmenter: %s role %s on %s%s", path, self.role, self.backend.value, " (warm start)" if opened.warm else ""
        )
        report("ready", f"{self.role} on {self.backend.value}" + (" (warm start)" if opened.warm else ""))

    # -- observation -----------------------------------------------------------------

    def subscribe(self, listener: Callable[[SegmentationResult], None]) -> Callable[[], None]:
        """Call ``listener(result)`` after every segmented frame; returns an unsubscribe function."""
        return self._listeners.add(listener)

    def snapshot(self) -> SegmenterStatus:
        """Current counters and the last result; never raises."""
        with self._lock:
            return SegmenterStatus(
                backend=self.backend.value,
                weights=self.weights_path,
                roles=tuple(self.weights_info.roles),
                frames=self._frames,
                accepted=self._accepted,
                mean_total_ms=self._total_ms / self._frames if self._frames else math.nan,
                last=self._last,
            )

    def _note(self, kind: str, note: str) -> None:
        # One log line per kind of conversion, not one per frame of a 30 fps stream.
        if kind not in self._notes_logged:
            self._notes_logged.add(kind)
            log.warning("segmentation: %s (noted once per kind)", note)

    def _to_255(self, image: np.ndarray) -> tuple[np.ndarray, list[str]]:
        # Integer and float frames on other scales (uint16, an envelope in [0, 1], dB) onto
        # the 0-255 scale the network was trained on, one stable mapping per Segmenter.
        a = np.asarray(image)
        if a.dtype == np.uint8 or a.dtype == bool or a.size == 0:
            return a, []
        try:
            out, notes = self._intensity(a)
        except TypeError as exc:
            raise SegmentationError(f"frame must be a numeric image: {exc}") from None
        for n in notes:
            self._note(n.key, n.message)
        return out, [n.message for n in notes]

    def _publish(self, result: SegmentationResult) -> None:
        with self._lock:
            self._frames += 1
            self._accepted += int(result.accepted)
            self._total_ms += result.timings_ms.get("total", 0.0)
            self._last = result
        self._listeners.notify(result)

    # -- segmentation ----------------------------------------------------------------

    def _to_frame(self, a64: np.ndarray, shape_hw: tuple[int, int]) -> np.ndarray:
        """A network-grid map onto a frame of ``shape_hw`` through the field of view, in [0, 1]."""
        if self.field_of_view == "full":
            return np.clip(_to_input_size(a64, shape_hw), 0.0, 1.0)
        window = self._window(shape_hw)
        return _place(np.clip(_to_input_size(a64, _window_hw(window)), 0.0, 1.0), window, shape_hw)

    def segment(self, image: np.ndarray, pixel_spacing_mm: object = None) -> SegmentationResult:
        """Segment one frame.

        Parameters
        ----------
        image : ndarray, shape (H, W), (H, W, 3|4), (1, H, W) or channel-first (3|4, H, W)
            Grey or RGB(A) ultrasound frame: uint8, float in [0, 255] or [0, 1], wider
            integers (scaled by their bit depth) or floats on any other range (mapped from
            the range the frames seen so far span; :mod:`app.imaging.intensity`).
        pixel_spacing_mm : (row_mm, col_mm) or float, optional
            The frame's pixel size. A frame whose field is well beyond the trained one
            (deeper or wider) is then segmented at the trained scale in overlapping windows
            (:mod:`app.segmentation.tiling`); without it, or for a frame of about the trained
            field, the whole frame is the network's one window.

        Returns
        -------
        SegmentationResult
            Mask and centroid at the input size.

        Raises
        ------
        SegmentationError
            If ``image`` is not an image (wrong number of dimensions, non-numeric).
        """
        t0 = time.perf_counter()
        scaled, notes = self._to_255(image)
        grey, note = to_grey(scaled)
        notes += [note] if note else []
        shape = (int(grey.shape[0]), int(grey.shape[1]))
        invalid = None
        if grey.size == 0:
            invalid = f"empty frame {shape}"
        elif not np.isfinite(grey).all():
            invalid = f"frame has {int((~np.isfinite(grey)).sum())} NaN/inf pixels"
        elif float(grey.max()) == float(grey.min()):
            invalid = f"constant frame (every pixel {float(grey.flat[0]):g})"
        if invalid:
            result = SegmentationResult(
                mask=np.zeros(shape, np.uint8),
                probability=np.zeros(shape, np.float32),
                centroid_px=None,
                confidence=0.0,
                accepted=False,
                verdict=Verdict.INVALID_INPUT,
                timings_ms={"total": (time.perf_counter() - t0) * 1e3},
                notes=(*notes, invalid),
            )
            self._publish(result)
            return result
        if note:
            self._note("colour", note)
        plan = None if pixel_spacing_mm is None else plan_tiles(shape, pixel_spacing_mm)
        if plan is not None:
            return self._segment_tiled(grey, shape, plan, notes, t0)
        if shape not in ((NET_SIZE_PX, NET_SIZE_PX), FRAME_SHAPE):
            resized = f"frame of {shape[0]}x{shape[1]} px resized to {NET_SIZE_PX}x{NET_SIZE_PX}, mask mapped back"
            notes.append(resized)
            self._note("resize", resized)
        batch = self._resize_one(grey)
        if self.grain_matching:
            matched, grain = match_grain(batch[0, 0])
            if grain.applied:
                batch = matched[None, None]
                fine = (
                    f"speckle finer than the training frames (lateral lag-1 correlation {grain.rho_x:.2f}): "
                    f"smoothed by {grain.sigma_x_px:.2f} x {grain.sigma_y_px:.2f} px (lateral x axial), "
                    f"grey levels shifted by {grain.grey_shift * 255:+.0f}"
                )
                notes.append(fine)
                self._note("grain", "speckle finer than the training frames: smoothed to match")
        t1 = time.perf_counter()
        prob64 = self._runner(batch)[0]
        disagreement = None
        if self._partner is not None:
            disagreement = np.abs(prob64 - self._partner(batch)[0])
        t2 = time.perf_counter()
        contact = contact_fraction(grey, self.config.dark_column_grey)
        prob = self._to_frame(prob64, shape)
        unc = None if disagreement is None else self._to_frame(disagreement, shape)
        work = delineation_shape(shape)
        pp = None
        if work != (NET_SIZE_PX, NET_SIZE_PX):
            # Delineate at the frame's own size (a large frame: scaled to fit 128 px): the
            # chain on the upsampled probabilities draws the boundary between the network's
            # pixels instead of resampling a 64 x 64 mask. Where it finds nothing, a vein
            # found at 64 x 64 still counts.
            prob_w = prob if work == shape else self._to_frame(prob64, work)
            unc_w = unc if work == shape or unc is None else self._to_frame(disagreement, work)
            pp = postprocess(prob_w, self.config, disagreement=unc_w, contact=contact)
            mask, centroid = pp.mask, pp.centroid_px
        if pp is None or pp.centroid_px is None:
            coarse = postprocess(prob64, self.config, disagreement=disagreement, contact=contact)
            if (pp is None or coarse.centroid_px is not None) and self.field_of_view == "full":
                pp, work, mask, centroid = coarse, (NET_SIZE_PX, NET_SIZE_PX), coarse.mask, coarse.centroid_px
            elif pp is None or coarse.centroid_px is not None:  # the window's grid, placed in the frame
                window = self._window(shape)
                win_hw = _window_hw(window)
                pp, work = coarse, shape
                mask = _place(_mask_to_input_size(coarse.mask, win_hw), window, shape)
                centroid = None
                if coarse.centroid_px is not None:
                    cx, cy = _map_centroid(coarse.centroid_px, win_hw)
                    centroid = (cx + window[1].start, cy + window[0].start)
        mask, centroid = _back_to_input(mask, centroid, prob, shape, work, self.config.threshold)
        t3 = time.perf_counter()
        return self._finish(mask, prob, centroid, pp, unc, (t0, t1, t2, t3), notes)

    def _finish(self, mask, prob, centroid, pp, unc, times, notes) -> SegmentationResult:
        t0, t1, t2, t3 = times
        result = SegmentationResult(
            mask=mask,
            probability=prob,
            centroid_px=centroid,
            confidence=pp.confidence,
            accepted=pp.accepted,
            verdict=pp.verdict,
            uncertainty=unc,
            timings_ms={
                "preprocess": (t1 - t0) * 1e3,
                "network": (t2 - t1) * 1e3,
                "postprocess": (t3 - t2) * 1e3,
                "total": (t3 - t0) * 1e3,
            },
            notes=tuple(notes),
            scores=dict(pp.scores),
        )
        self._publish(result)
        return result

    def _segment_tiled(
        self, grey: np.ndarray, shape: tuple[int, int], plan: TilePlan, notes: list[str], t0: float
    ) -> SegmentationResult:
        """A frame of a wider or deeper field: windows of the trained field at its scale, merged."""
        what = plan.describe()
        notes.append(what)
        self._note("tiled", what)
        (rh, rw), (ch, cw), (wh, ww) = plan.resampled_hw, plan.canvas_hw, plan.window_hw
        shrink = rh <= shape[0] and rw <= shape[1]
        g = cv2.resize(grey.astype(np.float32), (rw, rh), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        if plan.padded:  # a smaller field: the deeper rows and the sides continue the frame's edges
            left = plan.left_px
            g = cv2.copyMakeBorder(g, 0, ch - rh, left, cw - rw - left, cv2.BORDER_REPLICATE)
        batches = []
        for r, c in plan.origins:
            batch = self._resize_one(g[r : r + wh, c : c + ww])
            if self.grain_matching:
                matched, grain = match_grain(batch[0, 0])
                if grain.applied:
                    batch = matched[None, None]
            batches.append(batch)
        t1 = time.perf_counter()
        probs, gaps = [], []
        for batch in batches:
            p64 = self._runner(batch)[0]
            probs.append(self._to_frame(p64, (wh, ww)))
            if self._partner is not None:
                gaps.append(self._to_frame(np.abs(p64 - self._partner(batch)[0]), (wh, ww)))
        t2 = time.perf_counter()
        merged = plan.crop(merge(plan, probs))
        gap = plan.crop(merge(plan, gaps)) if gaps else None
        prob = np.clip(_to_input_size(merged, shape), 0.0, 1.0)
        unc = None if gap is None else np.clip(_to_input_size(gap, shape), 0.0, 1.0)
        work = delineation_shape(shape)
        prob_w = prob if work == shape else np.clip(_to_input_size(merged, work), 0.0, 1.0)
        unc_w = unc if work == shape or gap is None else np.clip(_to_input_size(gap, work), 0.0, 1.0)
        pp = postprocess(
            prob_w, self.config, disagreement=unc_w, contact=contact_fraction(grey, self.config.dark_column_grey)
        )
        mask, centroid = _back_to_input(pp.mask, pp.centroid_px, prob, shape, work, self.config.threshold)
        return self._finish(mask, prob, centroid, pp, unc, (t0, t1, t2, time.perf_counter()), notes)

    def segment_stream(
        self,
        source,
        max_frames: int | None = None,
        timeout_s: float = 1.0,
        native: bool = False,
        pixel_spacing_mm: object = None,
    ) -> Iterator[tuple[object, SegmentationResult]]:
        """Segment frames of a :class:`~app.imaging.source.FrameSource` as they arrive.

        The source must be open (or a context manager already entered). Stops at the end
        of a finite source, after ``max_frames``, or when the caller stops iterating.

        With ``native``, a frame the source resized to 70 x 70 is segmented at the size it
        arrived in (``frame.meta["native_image"]``) and the result is at that size: one
        resampling instead of two, and the boundary drawn at the finer grid (``venibot
        segment``; on this simulator's frames rendered at 80 x 48 to 256 x 256 that found
        more veins and raised DSC by 0.01-0.05 against mapping the 70 x 70 mask back).
        Without it (views overlaying ``frame.image``) every result is at 70 x 70.

        Each frame's ``meta["pixel_spacing_mm"]`` (of the frame as read), or ``pixel_spacing_mm``
        in its place for every frame, lets a frame of another field be segmented at the trained
        scale (:meth:`segment`); a spacing that cannot be used is noted and the frame seen whole.

        Yields
        ------
        (frame, result) : (Frame, SegmentationResult)

        Raises
        ------
        SourceError
            If the source fails (passed through from ``source.read``).
        """
        if max_frames is not None and max_frames < 0:
            raise SegmentationError(f"max_frames must be >= 0, got {max_frames}")
        count = 0
        while max_frames is None or count < max_frames:
            frame = source.read(timeout_s=timeout_s)
            if frame is None:
                return
            image = getattr(frame, "image", None)
            if image is None:
                raise SourceError(
                    f"source {getattr(source, 'uri', source)!r} returned {type(frame).__name__}, not a Frame"
                )
            meta = getattr(frame, "meta", None)
            meta = meta if isinstance(meta, dict) else {}
            spacing = meta.get("pixel_spacing_mm") if pixel_spacing_mm is None else pixel_spacing_mm
            if (
                pixel_spacing_mm is not None
                and meta.get("pixel_spacing_mm") is not None
                and "spacing-given" not in self._notes_logged  # said once; no check per frame after
            ):
                why = spacing_disagreement(pixel_spacing_mm, meta["pixel_spacing_mm"])
                if why:  # a wrong spacing can show an artery at a vein's size and shape: say it
                    self._note("spacing-given", f"{why}: the given spacing is used; check it")
            if native and isinstance(meta.get("native_image"), np.ndarray):
                image = meta["native_image"]
            elif spacing is not None and meta.get("original_shape"):  # the same field on the 70 x 70 grid
                (h0, w0), (h, w) = meta["original_shape"], np.shape(image)[:2]
                sr, sc = spacing if isinstance(spacing, list | tuple) and len(spacing) == 2 else (spacing, spacing)
                spacing = (float(sr) * h0 / h, float(sc) * w0 / w)
            if spacing is not None:
                try:
                    plan_tiles(np.shape(image)[:2], spacing)
                except SegmentationError as exc:  # metadata, not the frame: seen whole, and said
                    self._note("spacing", f"{exc}; frames are seen whole")
                    spacing = None
            yield frame, self.segment(image, pixel_spacing_mm=spacing)
            count += 1

"""``venibot segment``: segment the veins of a frame source into an ``.npz``.

Output arrays (one row per frame of the source, in order):

``masks``         (N, H, W) uint8 in {0, 1}, at the input frame size
``centroids``     (N, 2) float64, x = column, y = row in input pixels; NaN row = no vein
``confidence``    (N,) float64 in [0, 1]
``accepted``      (N,) bool, whether the robot may act on the frame
``reason``        (N,) str, the verdict (``accepted``, ``no_vein``, ``low_confidence``...)
``indices``       (N,) int64, ``Frame.index`` in the source
``timestamps_s``  (N,) float64, source clock
``total_ms``      (N,) float64, per-frame segmentation time
``backend``, ``weights``  0-d str arrays
``uncertainty``   (N, H, W) float16 ``|p_teacher - p_student|`` at the masks' size, only
                  with ``--uncertainty`` and a teacher/student weights file

**Scores** when the source carries masks (an ``.npz`` with ``masks``, ``NAME_mask.png`` beside
images, a simulator's truth): each frame that has a mask is scored against it at the size the
source read it in, the summary is printed (DSC over vein frames, centroid error over detected
vein frames and, as the paper reports it, over every vein frame with a miss placed at the top-left
corner; failures = vein frames with no vein found, false positives = vein-free frames
with one), ``--report R.json`` writes it (with one such summary per volunteer when the frames name
theirs, as dataset files and per-volunteer folders do), and the output also holds, per frame:

``scored``              (N,) bool, the frame had a mask (frames without one are unlabeled, not vein-free)
``has_vein``            (N,) bool, its mask is not empty
``dice``                (N,) float64, DSC; NaN when not scored or vein-free
``centroid_error_px``   (N,) float64, distance to the mask's mean pixel in the frame's pixels; NaN
                        when not scored, vein-free, or no vein was found (a failure)

A file's frame with NaN/inf pixels, or a damaged record of a recording, keeps its row: an
empty mask, a NaN centroid, confidence 0, not accepted, reason ``invalid_input`` (a live
source drops such frames, as it does for every view). An image file that cannot be decoded
stops the command with an error naming it, after writing the frames before it.

Frames are segmented at the size the source read them in (``Frame.meta["native_image"]``),
not at the 70 x 70 the sources deliver to views. A frame the source cut from a larger one (a
DICOM frame cut to its ultrasound region) gets its mask and centroid on the whole frame. A file whose frames differ in size gets
every mask (and uncertainty map) at 70 x 70 instead; centroids on that grid too.

The file is written atomically; if the source fails or the command is interrupted
midway, the frames done so far are still written before the error is reported.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.cli import SOURCE_HELP

if TYPE_CHECKING:  # the CLI starts without importing the segmentation stack
    from app.segmentation.startup import StartProgress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "segment",
        help="segment veins in a frame source (a file, folder, sim:, igtl://, camera:) into an .npz",
        description=(__doc__ or "").split("\n\n")[0],
    )
    p.add_argument("--source", required=True, help=SOURCE_HELP)
    p.add_argument("--frames", type=int, default=None, help="stop after N frames (required for live sources)")
    p.add_argument("--output", required=True, type=Path, help="output .npz")
    p.add_argument(
        "--weights",
        default=None,
        help="weights .safetensors, or 'default' / 'simulator' for the shipped files (default: the shipped default)",
    )
    p.add_argument(
        "--backend",
        default="auto",
        choices=["auto", "openvino-int8", "onnx-int8", "onnx-fp32", "torch-bf16", "torch-fp32"],
        help="inference back-end (default: fastest that agrees with eager fp32)",
    )
    p.add_argument(
        "--uncertainty", action="store_true", help="also run teacher/student and lower confidence on disagreement"
    )
    p.add_argument(
        "--no-grain-matching",
        action="store_true",
        help="feed frames with speckle far finer than the simulator's to the network unsmoothed",
    )
    p.add_argument(
        "--report", type=Path, default=None, help="write the scores against the source's masks to this .json"
    )
    p.add_argument(
        "--pixel-spacing-mm",
        default=None,
        metavar="R[,C]",
        help="the frames' pixel size in mm (rows, columns), for any source, in place of what it says: a frame of "
        "another field than the network's 24 x 14.4 mm is then segmented at the trained scale. Give the true size: "
        "a wrong one is worse than none (it can give an artery a vein's size and shape)",
    )
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for each frame (live sources)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


#: ``venibot segment`` suggests ``--pixel-spacing-mm`` when, of at least this many frames whose
#: spacing is unknown, a vein is found in fewer than this share (a field unlike the network's
#: misses most veins: DSC 0.29-0.33 and 57-65 % missed on 40 mm deep views, session 40).
FIELD_HINT_FRAMES = 20
FIELD_HINT_FOUND = 0.5


@dataclass(frozen=True, slots=True)
class _BoxMask:
    """A mask kept as its shape and the box around its pixels: a long video's masks at the
    input size (640 x 480 px each) would not fit in memory, the boxes of its veins do."""

    shape: tuple[int, int]
    origin_yx: tuple[int, int] = (0, 0)
    box: Any = None  # (h, w) uint8, or None for an empty mask

    @classmethod
    def of(cls, mask) -> _BoxMask:
        import numpy as np

        shape = (int(mask.shape[0]), int(mask.shape[1]))
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        if rows.size == 0:
            return cls(shape)
        y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        return cls(shape, (y0, x0), np.array(mask[y0:y1, x0:x1], np.uint8))

    def dense(self):
        import numpy as np

        out = np.zeros(self.shape, np.uint8)
        if self.box is not None:
            (y0, x0), (h, w) = self.origin_yx, self.box.shape
            out[y0 : y0 + h, x0 : x0 + w] = self.box
        return out


@dataclass(frozen=True, slots=True)
class _Row:
    """What the output keeps of one frame (not the probability maps: a video's would not fit)."""

    index: int
    timestamp_s: float
    mask: Any  # (H, W) uint8 at the input size, or its _BoxMask once kept; None for a doubtful frame
    centroid_px: tuple[float, float] | None
    confidence: float
    accepted: bool
    reason: str
    total_ms: float
    uncertainty: Any  # (H, W) float16 or None

    @classmethod
    def of(cls, frame, result, shape_hw: tuple[int, int]) -> _Row:
        import numpy as np

        mask, centroid = _rescale(result.mask, result.centroid_px, shape_hw)
        unc = None if result.uncertainty is None else _resized(result.uncertainty, shape_hw).astype(np.float16)
        return cls(frame.index, frame.timestamp_s, mask, centroid, float(result.confidence), bool(result.accepted),
                   str(result.reason), float(result.timings_ms.get("total", np.nan)), unc)  # fmt: skip

    def uncropped(self, offset_xy: tuple[int, int], shape_hw: tuple[int, int]) -> _Row:
        """This row on the whole frame a crop at ``offset_xy`` (x0, y0) was cut from."""
        import numpy as np

        (x0, y0), (h, w) = offset_xy, self.mask.shape
        mask = np.zeros(shape_hw, self.mask.dtype)
        mask[y0 : y0 + h, x0 : x0 + w] = self.mask
        unc = None
        if self.uncertainty is not None:
            unc = np.zeros(shape_hw, self.uncertainty.dtype)
            unc[y0 : y0 + h, x0 : x0 + w] = self.uncertainty
        c = None if self.centroid_px is None else (self.centroid_px[0] + x0, self.centroid_px[1] + y0)
        return replace(self, mask=mask, centroid_px=c, uncertainty=unc)

    def kept(self) -> _Row:
        """This row as the output keeps it until it is written: the mask as its box."""
        return (
            self if self.mask is None or isinstance(self.mask, _BoxMask) else replace(self, mask=_BoxMask.of(self.mask))
        )

    @classmethod
    def doubtful(cls, frame) -> _Row:
        """A frame the source flagged (NaN/inf pixels, a damaged record): no vein, confidence 0."""
        return cls(frame.index, frame.timestamp_s, None, None, 0.0, False, "invalid_input", 0.0, None)


def _score(scores, position: int, frame, row: _Row) -> None:
    """Score ``row`` against ``frame``'s mask, when it has one, on the grid the frame was read in."""
    import numpy as np

    truth = getattr(frame, "truth", None)
    if truth is None or truth.mask is None:
        return
    meta = frame.meta if isinstance(frame.meta, dict) else {}
    if row.mask is None:  # a frame the source could not read: no vein found
        pred, true = np.zeros_like(truth.mask), truth.mask
    else:
        pred, true = row.mask, meta.get("native_mask", truth.mask)
    group = None if meta.get("volunteer") is None else str(meta["volunteer"])
    scores.add(position, pred, true, row.centroid_px, group, accepted=row.accepted)


def _score_line(s: dict) -> str:
    def pct(num: int, rate) -> str:
        return f"{num} ({100 * rate:.1f} %)" if rate is not None else "-"

    dice = "-" if s["dice"]["mean"] is None else f"{s['dice']['mean']:.3f} ± {s['dice']['std']:.3f}"
    c = s["centroid_error_detected_px"]
    err = "-" if c["mean"] is None else f"{c['mean']:.2f} ± {c['std']:.2f} px over {c['n']} found"
    paper = s["centroid_error_px"]
    if paper["mean"] is not None and paper["n"] > c["n"]:  # the paper's figure differs only with misses
        err += f" ({paper['mean']:.2f} px over all {paper['n']}, a miss placed at the top-left corner)"
    return (f"segment: scored against the source's masks on {s['frames_scored']} frames ({s['vein_frames']} with a "
            f"vein, {s['vein_free_frames']} vein-free): DSC {dice}, centroid error {err}, failures "
            f"{pct(s['failures'], s['failure_rate'])}, false positives {pct(s['false_positives'], s['false_positive_rate'])}"
            + ("" if "accepted" not in s else
               f"; accepted by the reject rule: {pct(s['accepted'], s['acceptance_rate'])} of the vein frames, "
               f"{pct(s['false_accepts'], s['false_accept_rate'])} of the vein-free ones, and "
               f"{s['wrong_target_accepts']} masks off the vein"))  # fmt: skip


def _rescale(mask, centroid_px, shape_hw: tuple[int, int]):
    """``mask`` and ``centroid_px`` mapped from the mask's grid to ``shape_hw``."""
    import cv2
    import numpy as np

    h0, w0 = mask.shape
    h, w = shape_hw
    if (h0, w0) == (h, w):
        return mask, centroid_px
    out = (cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR) >= 0.5).astype(np.uint8)
    c = centroid_px
    if c is not None:
        c = ((c[0] + 0.5) * w / w0 - 0.5, (c[1] + 0.5) * h / h0 - 0.5)
    return out, c


def _resized(a, shape_hw: tuple[int, int]):
    """A float map (uncertainty) resampled to ``shape_hw``, in its own dtype."""
    import cv2
    import numpy as np

    if a.shape == shape_hw:
        return a
    return cv2.resize(a.astype(np.float32), (shape_hw[1], shape_hw[0]), interpolation=cv2.INTER_AREA).astype(a.dtype)


def _save(path: Path, rows: list[_Row], backend: str, weights: str, extra: dict | None = None) -> None:
    """Write the rows as OUT.npz, mask by mask (bounded memory), under a temporary name first."""
    import numpy as np

    from app.errors import RecordingError, SourceError
    from app.imaging.dataset import NpzStreamWriter
    from app.imaging.source import FRAME_SHAPE

    rows = [r.kept() for r in rows]
    shapes = {r.mask.shape for r in rows if r.mask is not None}
    if len(shapes) > 1:
        # Files with frames of several sizes: every mask at the delivered frame size (70 x 70).
        rows = [
            replace(r, **dict(zip(("mask", "centroid_px"), _rescale(r.mask.dense(), r.centroid_px, FRAME_SHAPE),
                                  strict=True)),
                    uncertainty=None if r.uncertainty is None else _resized(r.uncertainty, FRAME_SHAPE)).kept()
            if r.mask is not None else r
            for r in rows
        ]  # fmt: skip
    shape = shapes.pop() if len(shapes) == 1 else FRAME_SHAPE
    with_uncertainty = any(r.uncertainty is not None for r in rows)
    n = len(rows)
    centroids = np.full((n, 2), np.nan)
    for i, r in enumerate(rows):
        if r.centroid_px is not None:
            centroids[i] = r.centroid_px
    arrays = {
        "centroids": centroids,
        "confidence": np.array([r.confidence for r in rows], np.float64),
        "accepted": np.array([r.accepted for r in rows], bool),
        "reason": np.array([r.reason for r in rows], dtype="<U32"),
        "indices": np.array([r.index for r in rows], np.int64),
        "timestamps_s": np.array([r.timestamp_s for r in rows], np.float64),
        "total_ms": np.array([r.total_ms for r in rows], np.float64),
        **(extra or {}),
    }
    # Teacher/student disagreement at the masks' size, float16 to keep files small (a doubtful
    # frame's is 0, as its mask is).
    with_uncertainty = with_uncertainty and all(r.uncertainty is not None or r.mask is None for r in rows)
    members = {"masks": ((n, *shape), np.dtype(np.uint8))}
    if with_uncertainty:
        members["uncertainty"] = ((n, *shape), np.dtype(np.float16))
    members.update({name: (a.shape, a.dtype) for name, a in arrays.items()})
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with NpzStreamWriter(path, members, compresslevel=6) as writer:  # mostly-empty masks: small, still fast
            blank = np.zeros(shape, np.uint8)
            for r in rows:
                writer.append("masks", (blank if r.mask is None else r.mask.dense())[None])
                if with_uncertainty:
                    writer.append("uncertainty", (blank if r.uncertainty is None else r.uncertainty)[None])
            for name, a in arrays.items():
                writer.append(name, a)
            writer.put("backend", np.array(backend))
            writer.put("weights", np.array(weights))
            writer.finish()
    except (OSError, SourceError) as exc:
        raise RecordingError(f"cannot write {path}: {exc}; choose a writable --output") from None


def _write_report(path: Path, report: dict) -> None:
    import json

    from app.errors import RecordingError

    tmp = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(report, indent=1, default=float) + "\n")
        tmp.replace(path)
    except OSError as exc:
        raise RecordingError(f"cannot write {path}: {exc}; choose a writable --report") from None


def _print_start(progress: StartProgress) -> None:
    # A first start builds the engine for tens of seconds: say so rather than sit silent.
    if progress.stage in ("build_child", "build"):
        print(f"segment: {progress.message} ...", file=sys.stderr, flush=True)
    elif progress.stage == "ready" and progress.elapsed_s >= 2.0:
        print(f"segment: engine ready after {progress.elapsed_s:.1f} s", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from app.errors import ConfigError, SegmentationError, VenibotError
    from app.imaging.sources import make_source
    from app.segmentation.inference import Segmenter

    if args.frames is not None and args.frames < 1:
        raise ConfigError(f"--frames must be >= 1, got {args.frames}")
    if args.output.suffix.lower() != ".npz":
        raise ConfigError(f"--output must end in .npz, got {args.output}")
    if args.report is not None and args.report.suffix.lower() != ".json":
        raise ConfigError(f"--report must end in .json, got {args.report}")
    if args.timeout <= 0:
        raise ConfigError(f"--timeout must be > 0 s, got {args.timeout}")
    spacing = None
    if args.pixel_spacing_mm is not None:
        from app.errors import SourceError
        from app.imaging.sources import check_pixel_spacing

        try:
            spacing = check_pixel_spacing("--pixel-spacing-mm", args.pixel_spacing_mm)
        except SourceError as exc:
            raise ConfigError(str(exc)) from None
    # Create (not open) the source first: a bad URI fails before the model is built.
    is_file = ":" not in args.source.split("/")[0] or Path(args.source.split("?")[0]).exists()
    # A file keeps one row per frame: a doubtful one comes flagged, not dropped.
    source = make_source(args.source, **({"fps": 0, "keep_doubtful": True} if is_file else {}))
    if not is_file and args.frames is None:
        raise ConfigError(f"{args.source} is a live source with no end: give --frames N")
    segmenter = Segmenter(
        args.weights,
        backend=args.backend,
        uncertainty=args.uncertainty,
        grain_matching=not args.no_grain_matching,
        on_start=_print_start,
    )
    print(
        f"segment: weights {segmenter.weights_path} ({segmenter.role}), back-end {segmenter.backend.value}",
        file=sys.stderr,
    )
    from app.segmentation.metrics import RunningScores

    rows: list[_Row] = []
    spaced = False  # whether any frame's pixel spacing was known (its field could be checked)
    scores = RunningScores()
    error: BaseException | None = None
    with source:
        total = args.frames
        length = getattr(source, "length", None)
        if isinstance(length, int):
            total = length if total is None else min(total, length)
        elif args.frames is None and not is_file:
            raise ConfigError(f"{args.source} is a live source with no end: give --frames N")
        # A file of unknown length (a video whose container gives no frame count) is
        # read to its end, with an open-ended progress bar.
        bar = tqdm(total=total, desc="segment", unit="frame", file=sys.stderr, mininterval=0.5,
                   disable=args.no_progress)  # fmt: skip
        try:
            frames = segmenter.segment_stream(
                source, max_frames=args.frames, timeout_s=args.timeout, native=True, pixel_spacing_mm=spacing
            )
            for frame, result in frames:
                meta = frame.meta if isinstance(frame.meta, dict) else {}
                spaced = spaced or spacing is not None or meta.get("pixel_spacing_mm") is not None
                if meta.get("doubtful"):
                    row = _Row.doubtful(frame)
                    _score(scores, len(rows), frame, row)  # a frame it could not read: no vein found
                    rows.append(row)
                else:
                    shape = meta.get("original_shape", result.mask.shape)
                    row = _Row.of(frame, result, tuple(shape))
                    _score(scores, len(rows), frame, row)  # on the grid the mask came on (a DICOM's crop)
                    if "crop_px" in meta:  # a frame cut from a larger one (a scanner's DICOM): back onto it
                        row = row.uncropped(tuple(meta["crop_px"]), tuple(meta["uncropped_shape"]))
                    rows.append(row.kept())
                bar.update(1)
        except (VenibotError, KeyboardInterrupt) as exc:
            error = exc
        finally:
            bar.close()
    if not rows and error is None:
        raise SegmentationError(f"{args.source} delivered no frames; nothing written")
    _save(args.output, rows, segmenter.backend.value, segmenter.weights_path,
          scores.arrays(len(rows)) if len(scores) else None)  # fmt: skip
    n = len(rows)
    accepted = sum(r.accepted for r in rows)
    found = sum(r.centroid_px is not None for r in rows)
    print(f"segment: {n} frames -> {args.output} (vein found {found}, accepted {accepted})", file=sys.stderr)
    if len(scores):
        summary = scores.summary()
        print(_score_line(summary), file=sys.stderr)
        if args.report is not None:
            _write_report(args.report, {"source": args.source, "output": str(args.output),
                                        "weights": segmenter.weights_path, "backend": segmenter.backend.value,
                                        "frames": n, **summary})  # fmt: skip
    elif args.report is not None:
        print(f"segment: {args.source} carries no masks; nothing to score, no report written", file=sys.stderr)
    if not spaced and n >= FIELD_HINT_FRAMES and found < FIELD_HINT_FOUND * n:
        print(f"segment: a vein was found in only {found} of {n} frames. If they cover another field than the "
              "network's 24 mm deep x 14.4 mm wide (a deeper or wider view), say their pixel size with "
              "--pixel-spacing-mm R[,C] so that they are segmented at the trained scale", file=sys.stderr)  # fmt: skip
    if error is not None:
        print(f"segment: stopped early; the {n} frames segmented before it are in {args.output}", file=sys.stderr)
        raise error
    return 0

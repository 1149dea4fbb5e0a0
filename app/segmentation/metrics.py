"""Segmentation metrics of the paper, per frame, per volunteer and pooled.

Definitions (Sec. IV of the paper, made explicit):

DSC
    ``2 |P ∩ G| / (|P| + |G|)`` on frames whose ground truth has a vein ("vein frames").
    Frames with no vein in the truth are scored by the false-positive rate instead.
Centroid error, px
    Euclidean distance between the predicted and true centroids (mean pixel, x = column,
    y = row). On a **failure** (no vein predicted on a vein frame) the paper places the
    prediction at the top-left corner ``(0, 0)``: ``centroid_error_px`` follows that
    convention over all vein frames; ``centroid_error_detected_px`` is the error over the
    detected vein frames only.
Failure rate
    Share of vein frames with no vein predicted.
False-positive rate
    Share of vein-free frames where a vein is predicted.

When the ``accepted`` flags of the reject rule are given, the acceptance rate on vein
frames, the false-accept rate on vein-free frames and the centroid error over accepted
frames are reported too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from app.errors import SegmentationError

#: Where the paper places the prediction of a failed frame: the top-left corner (x, y).
FAILURE_CENTROID_PX = (0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Stat:
    """Mean ± standard deviation (population, ddof=0) of ``n`` values; NaN when ``n == 0``."""

    mean: float
    std: float
    n: int

    @classmethod
    def of(cls, values: np.ndarray | Sequence[float]) -> Stat:
        arr = np.asarray(values, dtype=np.float64)
        arr = arr[np.isfinite(arr)]
        if arr.size == 0:
            return cls(math.nan, math.nan, 0)
        return cls(float(arr.mean()), float(arr.std()), int(arr.size))

    def __str__(self) -> str:
        return f"{self.mean:.4f} ± {self.std:.4f}"


def dice(pred: np.ndarray, truth: np.ndarray) -> float:
    """Dice similarity coefficient of two binary masks; 1.0 when both are empty.

    Parameters
    ----------
    pred, truth : ndarray, shape (H, W)
        Masks; any non-zero value is foreground.
    """
    p = np.asarray(pred) > 0
    t = np.asarray(truth) > 0
    if p.shape != t.shape:
        raise SegmentationError(f"mask shapes differ: prediction {p.shape}, truth {t.shape}")
    denom = int(p.sum()) + int(t.sum())
    if denom == 0:
        return 1.0
    return 2.0 * int(np.logical_and(p, t).sum()) / denom


def mask_centroids(masks: np.ndarray) -> np.ndarray:
    """Mean pixel (x = column, y = row) of every mask; a NaN row for an empty mask.

    Parameters
    ----------
    masks : ndarray, shape (N, H, W)

    Returns
    -------
    ndarray, shape (N, 2), float64
    """
    masks = np.asarray(masks) > 0
    if masks.ndim != 3:
        raise SegmentationError(f"masks must be (N, H, W), got shape {masks.shape}")
    n, h, w = masks.shape
    area = masks.sum(axis=(1, 2)).astype(np.float64)
    cols = np.arange(w, dtype=np.float64)
    rows = np.arange(h, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = (masks.sum(axis=1) * cols).sum(axis=1) / area
        y = (masks.sum(axis=2) * rows).sum(axis=1) / area
    out = np.stack([x, y], axis=1)
    out[area == 0] = np.nan
    return out


@dataclass(frozen=True, slots=True)
class FrameScores:
    """Per-frame scores of :func:`score_frames`, all arrays of shape (N,).

    Attributes
    ----------
    has_vein : bool
        The truth has a vein.
    detected : bool
        A vein was predicted.
    dice : float64
        DSC; NaN on vein-free frames.
    centroid_error_px : float64
        Distance to the true centroid with the top-left convention for failures; NaN on
        vein-free frames.
    accepted : bool | None
        The reject rule's flags, when given.
    """

    has_vein: np.ndarray
    detected: np.ndarray
    dice: np.ndarray
    centroid_error_px: np.ndarray
    accepted: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.has_vein.size)

    def subset(self, index: np.ndarray) -> FrameScores:
        return FrameScores(
            self.has_vein[index],
            self.detected[index],
            self.dice[index],
            self.centroid_error_px[index],
            None if self.accepted is None else self.accepted[index],
        )


@dataclass(frozen=True, slots=True)
class MetricSummary:
    """Metrics of a set of frames (one volunteer, one fold, or everything).

    Rates are in [0, 1]; NaN when their denominator is 0.
    """

    n_frames: int
    n_vein_frames: int
    n_vein_free_frames: int
    dice: Stat
    centroid_error_px: Stat  # top-left convention over all vein frames
    centroid_error_detected_px: Stat  # detected vein frames only
    failure_rate: float
    false_positive_rate: float
    acceptance_rate: float = math.nan  # accepted / vein frames
    false_accept_rate: float = math.nan  # accepted / vein-free frames
    # accepted vein frames whose mask does not touch the vein (another structure: an artery, a
    # tendon) / vein frames: with the false accepts, the frames on which the robot would aim wrong
    wrong_target_accept_rate: float = math.nan
    centroid_error_accepted_px: Stat = field(default_factory=lambda: Stat(math.nan, math.nan, 0))

    def to_dict(self) -> dict:
        return asdict(self)


def _rate(num: int, den: int) -> float:
    return num / den if den else math.nan


def summarize(scores: FrameScores) -> MetricSummary:
    """Pool the per-frame scores into one :class:`MetricSummary`."""
    vein = scores.has_vein
    free = ~vein
    detected_vein = vein & scores.detected
    n_vein = int(vein.sum())
    n_free = int(free.sum())
    extra = {}
    if scores.accepted is not None:
        acc = scores.accepted
        extra = {
            "acceptance_rate": _rate(int((acc & vein).sum()), n_vein),
            "false_accept_rate": _rate(int((acc & free).sum()), n_free),
            "wrong_target_accept_rate": _rate(int((acc & detected_vein & (scores.dice == 0.0)).sum()), n_vein),
            "centroid_error_accepted_px": Stat.of(scores.centroid_error_px[acc & detected_vein]),
        }
    return MetricSummary(
        n_frames=len(scores),
        n_vein_frames=n_vein,
        n_vein_free_frames=n_free,
        dice=Stat.of(scores.dice[vein]),
        centroid_error_px=Stat.of(scores.centroid_error_px[vein]),
        centroid_error_detected_px=Stat.of(scores.centroid_error_px[detected_vein]),
        failure_rate=_rate(int((vein & ~scores.detected).sum()), n_vein),
        false_positive_rate=_rate(int((free & scores.detected).sum()), n_free),
        **extra,
    )


def score_frames(
    pred_masks: np.ndarray,
    true_masks: np.ndarray,
    pred_centroids_px: np.ndarray | None = None,
    true_centroids_px: np.ndarray | None = None,
    accepted: np.ndarray | None = None,
) -> FrameScores:
    """Per-frame DSC, centroid error, detection and truth flags.

    Parameters
    ----------
    pred_masks, true_masks : ndarray, shape (N, H, W)
        Post-processed predictions and ground truth; non-zero is vein.
    pred_centroids_px, true_centroids_px : ndarray, shape (N, 2), optional
        Centroids (x = column, y = row) with NaN rows for "no vein"; default: the mean
        pixel of each mask. Pass them when the centroids were measured at another
        resolution than the masks.
    accepted : ndarray, shape (N,), bool, optional
        The reject rule's flags.

    Raises
    ------
    SegmentationError
        On mismatched shapes or an empty set.
    """
    pred = np.asarray(pred_masks) > 0
    true = np.asarray(true_masks) > 0
    if pred.ndim != 3 or pred.shape != true.shape:
        raise SegmentationError(
            f"prediction and truth masks must both be (N, H, W) of equal shape, got {pred.shape} and {true.shape}"
        )
    n = pred.shape[0]
    if n == 0:
        raise SegmentationError("no frames to score; pass at least one (N, H, W) mask pair")
    pc = mask_centroids(pred) if pred_centroids_px is None else np.asarray(pred_centroids_px, np.float64)
    tc = mask_centroids(true) if true_centroids_px is None else np.asarray(true_centroids_px, np.float64)
    for name, c in (("pred_centroids_px", pc), ("true_centroids_px", tc)):
        if c.shape != (n, 2):
            raise SegmentationError(f"{name} must have shape ({n}, 2), got {c.shape}")
    has_vein = true.any(axis=(1, 2))
    detected = pred.any(axis=(1, 2))
    inter = np.logical_and(pred, true).sum(axis=(1, 2))
    denom = pred.sum(axis=(1, 2)) + true.sum(axis=(1, 2))
    dsc = np.where(has_vein, 2.0 * inter / np.maximum(denom, 1), np.nan)
    placed = np.where(np.isfinite(pc).all(axis=1, keepdims=True), pc, np.asarray(FAILURE_CENTROID_PX))
    placed = np.where(detected[:, None], placed, np.asarray(FAILURE_CENTROID_PX))
    err = np.linalg.norm(placed - tc, axis=1)
    err = np.where(has_vein & np.isfinite(tc).all(axis=1), err, np.nan)
    acc = None
    if accepted is not None:
        acc = np.asarray(accepted, dtype=bool)
        if acc.shape != (n,):
            raise SegmentationError(f"accepted must have shape ({n},), got {acc.shape}")
    return FrameScores(has_vein, detected, dsc.astype(np.float64), err.astype(np.float64), acc)


@dataclass(frozen=True, slots=True)
class Evaluation:
    """Pooled, per-group and across-group metrics.

    Attributes
    ----------
    overall : MetricSummary
        All frames pooled.
    per_group : dict[str, MetricSummary]
        One summary per group (volunteer id), in sorted order.
    across_groups : dict[str, Stat]
        Mean ± std over groups of each group's ``dice``, ``centroid_error_px``,
        ``centroid_error_detected_px`` means and ``failure_rate``, ``false_positive_rate``.
    frames : FrameScores
        The per-frame scores.
    """

    overall: MetricSummary
    per_group: dict
    across_groups: dict
    frames: FrameScores

    def to_dict(self) -> dict:
        return {
            "overall": self.overall.to_dict(),
            "per_group": {k: v.to_dict() for k, v in self.per_group.items()},
            "across_groups": {k: asdict(v) for k, v in self.across_groups.items()},
        }


def evaluate(
    pred_masks: np.ndarray,
    true_masks: np.ndarray,
    groups: Sequence | np.ndarray | None = None,
    pred_centroids_px: np.ndarray | None = None,
    true_centroids_px: np.ndarray | None = None,
    accepted: np.ndarray | None = None,
) -> Evaluation:
    """Score predictions against the truth, pooled and per volunteer.

    Parameters
    ----------
    pred_masks, true_masks : ndarray, shape (N, H, W)
    groups : sequence of length N, optional
        Volunteer id (or fold) of each frame; default: one group ``"all"``.
    pred_centroids_px, true_centroids_px, accepted
        See :func:`score_frames`.

    Examples
    --------
    >>> ev = evaluate(pred, truth, groups=volunteer_ids)   # doctest: +SKIP
    >>> print(ev.overall.dice, ev.overall.failure_rate)    # doctest: +SKIP
    """
    frames = score_frames(pred_masks, true_masks, pred_centroids_px, true_centroids_px, accepted)
    n = len(frames)
    labels = np.asarray(["all"] * n if groups is None else [str(g) for g in groups])
    if labels.shape != (n,):
        raise SegmentationError(f"groups must have one entry per frame ({n}), got {labels.shape}")
    per_group = {g: summarize(frames.subset(labels == g)) for g in sorted(set(labels.tolist()))}
    across = {
        "dice": Stat.of([s.dice.mean for s in per_group.values()]),
        "centroid_error_px": Stat.of([s.centroid_error_px.mean for s in per_group.values()]),
        "centroid_error_detected_px": Stat.of([s.centroid_error_detected_px.mean for s in per_group.values()]),
        "failure_rate": Stat.of([s.failure_rate for s in per_group.values()]),
        "false_positive_rate": Stat.of([s.false_positive_rate for s in per_group.values()]),
    }
    return Evaluation(overall=summarize(frames), per_group=per_group, across_groups=across, frames=frames)


# --------------------------------------------------------------------------- one frame at a time
@dataclass(frozen=True, slots=True)
class FrameScore:
    """One frame scored against its mask (:class:`RunningScores`).

    ``dice`` is NaN on a vein-free frame and 0 on a miss; ``centroid_error_px`` is NaN unless a
    vein was found on a vein frame (a distance in the pixels of the grid it was scored on);
    ``centroid_error_paper_px`` is the paper's: a miss measured from the top-left corner, NaN on a
    vein-free frame.
    """

    has_vein: bool
    detected: bool
    dice: float
    centroid_error_px: float
    group: str | None = None
    centroid_error_paper_px: float = math.nan
    accepted: bool | None = None  # the reject rule's verdict, when the caller gave it


class RunningScores:
    """Scores of a stream of frames against their masks, added one frame at a time.

    For tools that see frames as they come and cannot hold every mask (``venibot segment`` on
    a long file, a view beside a live source with truth): each frame is scored when it is
    added, on the grid of its prediction (the truth is resized there, nearest-neighbour, when it
    differs), and only its scores are kept. Keys are the caller's (row numbers in a file).
    """

    def __init__(self) -> None:
        self.scores: dict[int, FrameScore] = {}

    def __len__(self) -> int:
        return len(self.scores)

    def add(
        self,
        key: int,
        pred_mask: np.ndarray,
        true_mask: np.ndarray,
        pred_centroid_px: tuple[float, float] | None = None,
        group: str | None = None,
        accepted: bool | None = None,
    ) -> FrameScore:
        """Score one frame; ``pred_centroid_px`` defaults to the predicted mask's mean pixel;
        ``accepted`` (the reject rule's verdict) adds the acceptance figures to :meth:`summary`."""
        pred, true = np.asarray(pred_mask), np.asarray(true_mask)
        if pred.ndim != 2 or true.ndim != 2:
            raise SegmentationError(f"one frame's masks must be 2-D, got {pred.shape} and {true.shape}")
        if true.shape != pred.shape:
            import cv2

            true = cv2.resize((true > 0).astype(np.uint8), (pred.shape[1], pred.shape[0]),
                              interpolation=cv2.INTER_NEAREST)  # fmt: skip
        c = None if pred_centroid_px is None else np.array([pred_centroid_px], np.float64)
        s = score_frames(pred[None], true[None], pred_centroids_px=c)
        found = bool(s.detected[0])
        score = FrameScore(bool(s.has_vein[0]), found, float(s.dice[0]),
                           float(s.centroid_error_px[0]) if found else math.nan, group,
                           float(s.centroid_error_px[0]), None if accepted is None else bool(accepted))  # fmt: skip
        self.scores[key] = score
        return score

    def arrays(self, n: int) -> dict[str, np.ndarray]:
        """Per-row arrays over rows ``0 .. n-1``: ``scored``, ``has_vein``, ``dice``, ``centroid_error_px``."""
        out = {"scored": np.zeros(n, bool), "has_vein": np.zeros(n, bool), "dice": np.full(n, np.nan),
               "centroid_error_px": np.full(n, np.nan)}  # fmt: skip
        for key, s in self.scores.items():
            if 0 <= key < n:
                out["scored"][key], out["has_vein"][key] = True, s.has_vein
                out["dice"][key], out["centroid_error_px"][key] = s.dice, s.centroid_error_px
        return out

    def summary(self, keys: Sequence[int] | None = None, per_group: bool = True) -> dict:
        """JSON-ready summary: DSC over vein frames (a miss scores 0), centroid error over found vein
        frames (and the paper's, over every vein frame with a miss measured from the top-left corner),
        failures and false positives with their rates, and one such summary per group. Where every
        frame was added with its verdict: the accepted vein frames, the accepted vein-free ones
        (false accepts) and the accepted vein frames whose mask misses the vein (wrong target)."""
        keys = list(self.scores) if keys is None else list(keys)
        picked = [self.scores[k] for k in keys]
        vein = np.array([s.has_vein for s in picked], bool)
        found = np.array([s.detected for s in picked], bool)
        dice = np.array([s.dice for s in picked], float)
        err = np.array([s.centroid_error_px for s in picked], float)
        err_paper = np.array([s.centroid_error_paper_px for s in picked], float)
        n_vein, n_free = int(vein.sum()), int((~vein).sum())

        def stat(x: np.ndarray) -> dict:
            x = x[np.isfinite(x)]
            return {"mean": float(x.mean()) if x.size else None, "std": float(x.std()) if x.size else None,
                    "n": int(x.size)}  # fmt: skip

        out = {
            "frames_scored": len(keys), "vein_frames": n_vein, "vein_free_frames": n_free,
            "dice": stat(dice[vein]), "centroid_error_detected_px": stat(err[vein & found]),
            "centroid_error_px": stat(err_paper[vein]),
            "failures": int((vein & ~found).sum()),
            "failure_rate": float((vein & ~found).sum() / n_vein) if n_vein else None,
            "false_positives": int((~vein & found).sum()),
            "false_positive_rate": float((~vein & found).sum() / n_free) if n_free else None,
        }  # fmt: skip
        if picked and all(s.accepted is not None for s in picked):
            acc = np.array([s.accepted for s in picked], bool)
            wrong = acc & vein & found & (dice == 0.0)
            out.update({
                "accepted": int((acc & vein).sum()),
                "acceptance_rate": float((acc & vein).sum() / n_vein) if n_vein else None,
                "false_accepts": int((acc & ~vein).sum()),
                "false_accept_rate": float((acc & ~vein).sum() / n_free) if n_free else None,
                "wrong_target_accepts": int(wrong.sum()),
                "wrong_target_accept_rate": float(wrong.sum() / n_vein) if n_vein else None,
            })  # fmt: skip
        groups = {self.scores[k].group for k in keys} - {None}
        if per_group and groups:
            out["per_volunteer"] = {
                g: self.summary([k for k in keys if self.scores[k].group == g], per_group=False)
                for g in sorted(groups, key=lambda g: (len(g), g))
            }
        return out

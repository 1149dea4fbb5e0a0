"""Post-processing of a vein probability map into a mask, a centroid and a verdict.

The chain follows the paper (Sec. III-C): binarize, **opening** to remove outliers,
**closing** to link broken regions of the vein, keep the **largest connected component**,
and take the **centroid as the mean pixel** of the kept mask, ``x = mean column``,
``y = mean row``.

The paper does not size its opening. At the network's 64 x 64 resolution a flattened
(compressed) vein is 1-2 px high, and an opening with even the smallest 3 x 3 element
erases it: on the simulated validation set ``data/sim_val_s11.npz`` (shipped weights of
09:19, int8) the failure rate was 41.6 % with that opening against 18.1 % without, DSC
0.50 against 0.62. The default opening is therefore an **area opening** (an opening in
the morphological sense: it removes 8-connected specks under ``min_component_px``
pixels, whatever their shape, and keeps thin veins): failure 21.7 %, DSC 0.62,
false-positive rate 15.2 % (cross 3 x 3: 7.6 %, none: 16.5 %). The structuring-element
opening stays available as ``PostprocessConfig(opening="structural")``.

On top of the paper, every mask gets a scalar **confidence** in [0, 1] and an
``accepted`` flag: the robot only moves on an accepted mask. The confidence is the
product of three scores, each in [0, 1]:

``margin``
    How far the mean probability inside the kept component lies above the threshold,
    ``(mean_p_in - threshold) / (1 - threshold)``. A mask the network barely believes
    in scores near 0.
``concentration``
    The share of the confident probability mass (pixels with ``p >= mass_floor``) that
    lies in the kept component (dilated by ``halo_px`` so its soft rim counts as its
    own). Two rival blobs, or a scattered map, score low.
``agreement``
    Only when a teacher/student pair is at hand: ``1 - mean |p_T - p_S|`` inside the kept
    component, scaled so a mean disagreement of ``max_disagreement`` gives 0.

The mask is accepted when the confidence reaches ``accept_confidence``, the kept area
lies within ``[min_area_fraction, max_area_fraction]`` of the image **and**, when the
caller passes the frame's :func:`contact_fraction`, at least ``min_contact_fraction`` of
the image columns show tissue (no air under part of the probe). A map with
NaN/inf, an empty map and an all-background map give ``no vein`` with confidence 0.
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.errors import SegmentationError


class Verdict(enum.Enum):
    """Why a mask was accepted or rejected (first failing check wins)."""

    ACCEPTED = "accepted"
    NO_VEIN = "no_vein"  # nothing above threshold survives the morphology
    INVALID_INPUT = "invalid_input"  # NaN/inf/constant image or probability map
    POOR_CONTACT = "poor_contact"  # part of the probe face images air (black columns)
    AREA_TOO_SMALL = "area_too_small"
    AREA_TOO_LARGE = "area_too_large"
    LOW_CONFIDENCE = "low_confidence"  # margin x concentration x agreement too low


@dataclass(frozen=True, slots=True)
class PostprocessConfig:
    """Thresholds of the post-processing and of the reject rule.

    Attributes
    ----------
    threshold : float
        Vein probability above which a pixel is foreground (``p >= threshold``), in (0, 1).
    opening : str
        ``"area"`` (default): remove 8-connected components under ``min_component_px``
        pixels; ``"structural"``: opening with the ``open_kernel_px`` element.
    min_component_px : int
        Smallest component the area opening keeps, in pixels of the probability map.
    open_kernel_px, close_kernel_px : int
        Side of the elliptical structuring element of the structural opening / the
        closing, in pixels of the probability map; odd, >= 1 (1 disables the operation).
        A 3 x 3 closing bridges 1-2 px gaps.
    connectivity : int
        4 or 8, for the connected components.
    mass_floor : float
        Probability above which a pixel's mass counts for the concentration score.
    halo_px : int
        Dilation of the kept component, in pixels, before measuring concentration, so the
        soft rim (``mass_floor <= p < threshold``) of the vein counts as the vein's own.
    min_area_fraction, max_area_fraction : float
        Plausible area of a vein lumen, as a fraction of the image. Simulated veins
        (``data/sim_test_s12.npz``) cover 0.06-4.9 % of the frame, median 0.65 %, 1st
        percentile 0.12 %; below 0.1 % (~4 px at 64 x 64, what survives the opening) or
        above 25 % the mask is rejected.
    accept_confidence : float
        Confidence at or above which a plausible mask is accepted. Chosen on the
        simulated validation set ``data/sim_val_s11.npz`` with the shipped mean-teacher
        weights of 09:19 (teacher, int8): detections within 1.5 px of the truth had
        confidence 0.34-0.51 (5th-95th percentile; focal loss makes the network
        under-confident); 0.3 accepted 82 % of them, 0.5 only 2 %.
    min_contact_fraction : float
        Share of image columns that must show tissue (column mean above
        ``dark_column_grey``) for any mask to be accepted: where the flat probe misses the
        curved arm the beam images air and the frame is doubtful. 0 disables the check
        (for scanners whose frames carry black margins).
    dark_column_grey : float
        Column mean grey level (0-255) below which a column counts as air.
    max_disagreement : float
        Mean teacher/student disagreement inside the mask at which ``agreement`` is 0.
    presence_threshold : float
        Peak vein probability the kept component must reach to count as a vein at all; one
        that stays under it is dropped (``NO_VEIN``). 0 (default) disables the check; a
        weights file may carry the value it was validated with (``Segmenter``).
    grow_threshold : float
        Hysteresis: once a vein is found at ``threshold``, its mask grows over the
        connected pixels with ``p >= grow_threshold`` (in ``(0, threshold)``), no further
        than ``grow_px`` pixels from it. Whether a vein is found, the verdict and the
        confidence are those of the ungrown mask. 0 (default) disables it: on the shipped
        weights every setting tried lowered DSC (``docs/results/segmentation-rounds.md``).
    grow_px : int
        Farthest the growth reaches from the mask found at ``threshold``, in pixels of
        the probability map (>= 1).
    """

    threshold: float = 0.5
    opening: str = "area"
    min_component_px: int = 3
    open_kernel_px: int = 3
    close_kernel_px: int = 3
    connectivity: int = 8
    mass_floor: float = 0.25
    halo_px: int = 2
    min_area_fraction: float = 0.001
    max_area_fraction: float = 0.25
    accept_confidence: float = 0.3
    max_disagreement: float = 0.5
    min_contact_fraction: float = 0.85
    dark_column_grey: float = 12.0
    presence_threshold: float = 0.0
    grow_threshold: float = 0.0
    grow_px: int = 2

    def __post_init__(self) -> None:
        if not (isinstance(self.grow_threshold, int | float) and 0.0 <= self.grow_threshold < self.threshold):
            raise ValueError(
                f"PostprocessConfig.grow_threshold must lie in [0, threshold={self.threshold}), "
                f"got {self.grow_threshold!r}"
            )
        if not (isinstance(self.grow_px, int) and self.grow_px >= 1):
            raise ValueError(f"PostprocessConfig.grow_px must be an integer >= 1, got {self.grow_px!r}")
        if not (isinstance(self.presence_threshold, int | float) and 0.0 <= self.presence_threshold < 1.0):
            raise ValueError(
                f"PostprocessConfig.presence_threshold must lie in [0, 1), got {self.presence_threshold!r}"
            )
        if not (0.0 <= self.min_contact_fraction <= 1.0):
            raise ValueError(
                f"PostprocessConfig.min_contact_fraction must lie in [0, 1], got {self.min_contact_fraction!r}"
            )
        if not (math.isfinite(self.dark_column_grey) and 0.0 <= self.dark_column_grey < 255.0):
            raise ValueError(f"PostprocessConfig.dark_column_grey must lie in [0, 255), got {self.dark_column_grey!r}")
        for name in ("threshold", "mass_floor", "accept_confidence", "max_disagreement"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 < value < 1.0):
                raise ValueError(f"PostprocessConfig.{name} must lie in (0, 1), got {value!r}")
        for name in ("open_kernel_px", "close_kernel_px"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1 and value % 2 == 1):
                raise ValueError(f"PostprocessConfig.{name} must be an odd integer >= 1, got {value!r}")
        if self.opening not in ("area", "structural"):
            raise ValueError(f"PostprocessConfig.opening must be 'area' or 'structural', got {self.opening!r}")
        if not (isinstance(self.min_component_px, int) and self.min_component_px >= 1):
            raise ValueError(
                f"PostprocessConfig.min_component_px must be an integer >= 1, got {self.min_component_px!r}"
            )
        if self.connectivity not in (4, 8):
            raise ValueError(f"PostprocessConfig.connectivity must be 4 or 8, got {self.connectivity!r}")
        if not (isinstance(self.halo_px, int) and self.halo_px >= 0):
            raise ValueError(f"PostprocessConfig.halo_px must be an integer >= 0, got {self.halo_px!r}")
        if not (0.0 <= self.min_area_fraction < self.max_area_fraction <= 1.0):
            raise ValueError(
                "PostprocessConfig area fractions must satisfy 0 <= min < max <= 1, got "
                f"min={self.min_area_fraction!r}, max={self.max_area_fraction!r}"
            )
        if self.mass_floor > self.threshold:
            raise ValueError(
                f"PostprocessConfig.mass_floor {self.mass_floor} must not exceed threshold {self.threshold}"
            )


#: The shipped post-processing and reject thresholds.
DEFAULT_CONFIG = PostprocessConfig()


@dataclass(frozen=True, slots=True)
class PostprocessResult:
    """Outcome of :func:`postprocess` at the probability map's resolution.

    Attributes
    ----------
    mask : ndarray, shape (H, W), uint8 in {0, 1}
        The kept vein component (all zeros when no vein).
    centroid_px : tuple[float, float] | None
        Mean pixel (x = column, y = row) of ``mask``; ``None`` when no vein.
    area_px : int
        Pixels in ``mask``.
    confidence : float
        In [0, 1]; 0 when no vein or invalid input.
    accepted : bool
        Whether the robot may act on this mask.
    verdict : Verdict
        Why it was accepted or rejected.
    scores : dict[str, float]
        The individual scores (``margin``, ``concentration``, ``agreement``,
        ``area_fraction``) for logs and the GUI.
    """

    mask: np.ndarray
    centroid_px: tuple[float, float] | None
    area_px: int
    confidence: float
    accepted: bool
    verdict: Verdict
    scores: dict

    def __post_init__(self) -> None:
        if self.mask.ndim != 2 or self.mask.dtype != np.uint8:
            raise ValueError(f"mask must be (H, W) uint8, got {self.mask.shape} {self.mask.dtype}")
        if not (0.0 <= self.confidence <= 1.0):
            raise ValueError(f"confidence must lie in [0, 1], got {self.confidence!r}")
        if self.accepted and self.centroid_px is None:
            raise ValueError("an accepted result must have a centroid")

    @property
    def reason(self) -> str:
        """``verdict.value``, a short machine-readable string."""
        return self.verdict.value


def _check_map(prob: np.ndarray, name: str = "probability map") -> np.ndarray:
    prob = np.asarray(prob)
    if prob.ndim != 2 or prob.shape[0] < 1 or prob.shape[1] < 1:
        raise SegmentationError(f"{name} must be a 2-D (H, W) array, got shape {prob.shape}; pass one frame at a time")
    if not (np.issubdtype(prob.dtype, np.floating) or np.issubdtype(prob.dtype, np.integer) or prob.dtype == bool):
        raise SegmentationError(f"{name} must be numeric, got dtype {prob.dtype}")
    return prob


@functools.lru_cache(maxsize=16)
def _kernel(size_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size_px, size_px))


def binarize(prob: np.ndarray, threshold: float = DEFAULT_CONFIG.threshold) -> np.ndarray:
    """Foreground where ``prob >= threshold`` (NaN is background).

    Parameters
    ----------
    prob : ndarray, shape (H, W)
        Vein probability in [0, 1].

    Returns
    -------
    ndarray, shape (H, W), uint8 in {0, 1}
    """
    prob = _check_map(prob)
    with np.errstate(invalid="ignore"):
        return (prob >= threshold).astype(np.uint8)


def open_close(mask: np.ndarray, open_kernel_px: int = 3, close_kernel_px: int = 3) -> np.ndarray:
    """Opening (removes outliers smaller than the element) then closing (links gaps).

    Parameters
    ----------
    mask : ndarray, shape (H, W), values in {0, 1}

    Returns
    -------
    ndarray, shape (H, W), uint8 in {0, 1}
    """
    out = (_check_map(mask, "mask") > 0).astype(np.uint8)
    # cv2's default border value is neutral for each of erosion and dilation, so pixels
    # outside the image neither erode a vein touching the edge nor grow one.
    if open_kernel_px > 1:
        out = cv2.morphologyEx(out, cv2.MORPH_OPEN, _kernel(open_kernel_px))
    if close_kernel_px > 1:
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, _kernel(close_kernel_px))
    return out


def area_open(mask: np.ndarray, min_component_px: int = 3, connectivity: int = 8) -> np.ndarray:
    """Area opening: remove connected components smaller than ``min_component_px`` pixels.

    Returns
    -------
    ndarray, shape (H, W), uint8 in {0, 1}
    """
    binary = (_check_map(mask, "mask") > 0).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=connectivity)
    keep = np.zeros(count, np.uint8)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_component_px
    return keep[labels]


def largest_component(mask: np.ndarray, connectivity: int = 8) -> np.ndarray:
    """Keep only the largest connected foreground component.

    Ties go to the component met first in raster order (row-major), so the result is
    deterministic.

    Returns
    -------
    ndarray, shape (H, W), uint8 in {0, 1}
        All zeros when ``mask`` has no foreground.
    """
    binary = (_check_map(mask, "mask") > 0).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=connectivity)
    if count <= 1:
        return np.zeros_like(binary)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = 1 + int(np.argmax(areas))  # argmax returns the first maximum: lowest label
    return (labels == keep).astype(np.uint8)


def grow_mask(
    prob: np.ndarray, mask: np.ndarray, grow_threshold: float, grow_px: int, connectivity: int = 8
) -> np.ndarray:
    """``mask`` grown over the pixels with ``prob >= grow_threshold`` connected to it.

    The growth stays within ``grow_px`` pixels (an elliptical dilation) of ``mask``, so a
    low plateau cannot carry the mask onto a neighbouring structure.

    Returns
    -------
    ndarray, shape (H, W), uint8 in {0, 1}
        A superset of ``mask``; ``mask`` itself where it is empty.
    """
    core = (_check_map(mask, "mask") > 0).astype(np.uint8)
    if not core.any():
        return core
    with np.errstate(invalid="ignore"):
        low = (_check_map(prob) >= grow_threshold).astype(np.uint8)
    low &= cv2.dilate(core, _kernel(2 * grow_px + 1))
    low |= core
    _, labels = cv2.connectedComponents(low, connectivity=connectivity)
    keep = np.zeros(int(labels.max()) + 1, np.uint8)
    keep[np.unique(labels[core > 0])] = 1  # core pixels are never background (label 0)
    return keep[labels]


def centroid_px(mask: np.ndarray) -> tuple[float, float] | None:
    """Mean pixel of a mask: ``(x, y) = (mean column, mean row)``, or ``None`` if empty.

    This is the paper's Eq. (1), exactly: the average of the coordinates of all mask pixels.
    """
    rows, cols = np.nonzero(_check_map(mask, "mask"))
    if rows.size == 0:
        return None
    return float(cols.mean()), float(rows.mean())


def _empty(shape: tuple[int, int], verdict: Verdict, scores: dict | None = None) -> PostprocessResult:
    return PostprocessResult(
        mask=np.zeros(shape, np.uint8),
        centroid_px=None,
        area_px=0,
        confidence=0.0,
        accepted=False,
        verdict=verdict,
        scores=scores or {},
    )


def contact_fraction(image: np.ndarray, dark_column_grey: float = DEFAULT_CONFIG.dark_column_grey) -> float:
    """Share of image columns that show tissue: column mean grey above ``dark_column_grey``.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Grey frame on the 0-255 scale.
    """
    image = _check_map(image, "image")
    return float((image.astype(np.float32).mean(axis=0) > dark_column_grey).mean())


def postprocess(
    prob: np.ndarray,
    config: PostprocessConfig = DEFAULT_CONFIG,
    disagreement: np.ndarray | None = None,
    contact: float | None = None,
) -> PostprocessResult:
    """Turn a vein probability map into a kept mask, its centroid and a verdict.

    Parameters
    ----------
    prob : ndarray, shape (H, W), float
        Vein probability in [0, 1] (values outside are clipped; NaN/inf make the map
        invalid).
    config : PostprocessConfig
        Thresholds; default :data:`DEFAULT_CONFIG`.
    disagreement : ndarray, shape (H, W), optional
        Per-pixel ``|p_teacher - p_student|``; lowers the confidence where the two models
        disagree inside the mask.
    contact : float, optional
        :func:`contact_fraction` of the input frame; below ``config.min_contact_fraction``
        the mask is kept but not accepted (``POOR_CONTACT``).

    Returns
    -------
    PostprocessResult

    Raises
    ------
    SegmentationError
        If ``prob`` is not a 2-D numeric array or ``disagreement`` has another shape.
    """
    prob = _check_map(prob)
    shape = (int(prob.shape[0]), int(prob.shape[1]))
    if disagreement is not None:
        disagreement = _check_map(disagreement, "disagreement map")
        if disagreement.shape != prob.shape:
            raise SegmentationError(
                f"disagreement map shape {disagreement.shape} differs from probability map shape {prob.shape}"
            )
    prob = prob.astype(np.float32, copy=False)
    if not np.isfinite(prob).all() or (disagreement is not None and not np.isfinite(disagreement).all()):
        return _empty(shape, Verdict.INVALID_INPUT)
    prob = np.clip(prob, 0.0, 1.0)

    binary = binarize(prob, config.threshold)
    if config.opening == "area":
        opened = open_close(area_open(binary, config.min_component_px, config.connectivity), 1, config.close_kernel_px)
    else:
        opened = open_close(binary, config.open_kernel_px, config.close_kernel_px)
    mask = largest_component(opened, config.connectivity)
    area_px = int(mask.sum())
    if area_px == 0:
        return _empty(shape, Verdict.NO_VEIN)
    inside = mask.astype(bool)
    if config.presence_threshold > 0.0 and float(prob[inside].max()) < config.presence_threshold:
        return _empty(shape, Verdict.NO_VEIN)

    mean_in = float(prob[inside].mean())
    margin = min(max((mean_in - config.threshold) / (1.0 - config.threshold), 0.0), 1.0)

    region = inside
    if config.halo_px > 0:
        region = cv2.dilate(mask, _kernel(2 * config.halo_px + 1)).astype(bool)
    weights = np.where(prob >= config.mass_floor, prob, 0.0)
    total = float(weights.sum())
    concentration = float(weights[region].sum()) / total if total > 0 else 0.0

    agreement = 1.0
    if disagreement is not None:
        mean_dis = float(np.abs(disagreement[inside]).mean())
        agreement = min(max(1.0 - mean_dis / config.max_disagreement, 0.0), 1.0)

    confidence = min(max(margin * concentration * agreement, 0.0), 1.0)
    area_fraction = area_px / float(prob.size)
    scores = {
        "margin": margin,
        "concentration": concentration,
        "agreement": agreement,
        "area_fraction": area_fraction,
    }
    if contact is not None:
        scores["contact"] = float(contact)
    if contact is not None and contact < config.min_contact_fraction:
        verdict = Verdict.POOR_CONTACT
    elif area_fraction < config.min_area_fraction:
        verdict = Verdict.AREA_TOO_SMALL
    elif area_fraction > config.max_area_fraction:
        verdict = Verdict.AREA_TOO_LARGE
    elif confidence < config.accept_confidence:
        verdict = Verdict.LOW_CONFIDENCE
    else:
        verdict = Verdict.ACCEPTED
    if config.grow_threshold > 0.0:
        mask = grow_mask(prob, mask, config.grow_threshold, config.grow_px, config.connectivity)
        area_px = int(mask.sum())
    return PostprocessResult(
        mask=mask,
        centroid_px=centroid_px(mask),
        area_px=area_px,
        confidence=confidence,
        accepted=verdict is Verdict.ACCEPTED,
        verdict=verdict,
        scores=scores,
    )

"""Speckle-grain matching: frames with much finer speckle than the simulator's are smoothed.

The network learned its texture from this project's simulator, whose speckle is long
laterally: on the 64 x 64 network input the lag-1 autocorrelation of the speckle (the slow
trend removed) is 0.82-1.0 laterally (median 0.91) and 0.47 axially (median). Frames from
other simulators can be nearly white: pymust's plane-wave frames have 0.30-0.41 laterally,
and there the network missed most veins. Such frames are blurred, axis by axis, to the
simulator's grain, and their grey levels shifted to the simulator's median (smoothed, they
are brighter and flatter than its frames); every other frame reaches the network untouched.

Model: speckle with a Gaussian autocorrelation ``exp(-d^2 / (4 s^2))`` has lag-1 value
``rho = exp(-1 / (4 s^2))``; a Gaussian blur of ``sigma`` widens it to
``s^2 + sigma^2``. So the blur that takes ``rho`` to ``rho_ref`` is
``sigma = sqrt(max(0, s^2(rho_ref) - s^2(rho)))`` (``s^2 = 0`` for ``rho <= 0``). The
model is approximate: measured after the trend removal, the result falls a little short of
the reference (0.83 for a target of 0.86 at 1.3 px), more for sub-pixel blurs, whose
sampled kernels correlate less than the continuous model says.

Measured (``docs/results/logs/speckle_grain_stats.py``; the rule, its addendum and its
revision in ``docs/results/logs/grain_matching_rule.md``): no simulator frame triggers it;
pymust test frames 11 -> 18 of 30 veins found (as 160 x 140 PNGs 15 -> 21), no false mask.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

#: Lateral lag-1 correlation below which a frame is matched: 0.17 under the finest simulator
#: frame (0.82; multi-grid 0.87), over every white-speckle frame seen (pymust 0.30-0.41 at
#: 70 x 70; upsampled to 100-256 px and resized back by the engine, 0.48-0.62).
TRIGGER_RHO_X = 0.65
#: The simulator's median lag-1 correlations on the network input (lateral, axial).
REFERENCE_RHO = (0.91, 0.47)
#: The simulator's typical grey level (median over ``sim_train_s20`` of each input's median,
#: 0-1 scale); a smoothed frame's median is moved here.
REFERENCE_MEDIAN_GREY = 0.464
#: Sigma of the Gaussian that removes the slow trend (anatomy, depth gain) before measuring, px.
TREND_SIGMA_PX = 4.0


@dataclass(frozen=True, slots=True)
class GrainMatch:
    """What :func:`match_grain` measured and did: lag-1 correlations, the blur (px), the grey shift."""

    rho_x: float
    rho_y: float
    sigma_x_px: float = 0.0
    sigma_y_px: float = 0.0
    grey_shift: float = 0.0

    @property
    def applied(self) -> bool:
        return self.sigma_x_px > 0.0 or self.sigma_y_px > 0.0


def lag1_correlation(image: np.ndarray) -> tuple[float, float]:
    """Lateral and axial lag-1 autocorrelation of ``image``'s texture (trend removed).

    ``image`` is (H, W), H and W >= 2. A frame without texture gives (1.0, 1.0): it is
    never blurred.
    """
    g = np.asarray(image, np.float32)
    h, w = g.shape
    r = g - cv2.GaussianBlur(g, (0, 0), TREND_SIGMA_PX)
    flat = r.ravel()
    var = float(np.dot(flat, flat)) / (h * w)
    if not var > 1e-12:
        return 1.0, 1.0
    # Row-major neighbours as dot products of shifted views (~3x faster than masked means);
    # the lateral one less the products across row ends.
    lateral = float(np.dot(flat[1:], flat[:-1])) - float(np.dot(r[1:, 0], r[:-1, -1]))
    axial = float(np.dot(flat[w:], flat[:-w]))
    return lateral / (h * (w - 1)) / var, axial / ((h - 1) * w) / var


def _width_sq(rho: float) -> float:
    if rho <= 0.0:
        return 0.0
    return -1.0 / (4.0 * math.log(min(rho, 1.0 - 1e-9)))


def matching_sigma_px(rho: float, reference_rho: float) -> float:
    """Gaussian blur (px) that takes a lag-1 correlation ``rho`` to ``reference_rho`` (0 if already coarser)."""
    return math.sqrt(max(0.0, _width_sq(reference_rho) - _width_sq(rho)))


def match_grain(
    image: np.ndarray,
    trigger_rho_x: float = TRIGGER_RHO_X,
    reference: tuple[float, float] = REFERENCE_RHO,
    reference_median: float | None = REFERENCE_MEDIAN_GREY,
) -> tuple[np.ndarray, GrainMatch]:
    """``image`` (the network input, (H, W) float32 in [0, 1]) with its speckle matched, and what was done.

    Returned unchanged (the same array) unless its lateral correlation is under
    ``trigger_rho_x``; then blurred per axis by :func:`matching_sigma_px` to ``reference``
    and its grey levels shifted so that its median is ``reference_median`` (clipped to
    [0, 1]; ``None``: no shift).
    """
    rho_x, rho_y = lag1_correlation(image)
    if not rho_x < trigger_rho_x:
        return image, GrainMatch(rho_x, rho_y)
    sx, sy = matching_sigma_px(rho_x, reference[0]), matching_sigma_px(rho_y, reference[1])
    if sx == 0.0 and sy == 0.0:
        return image, GrainMatch(rho_x, rho_y)
    ksize = tuple(2 * math.ceil(3.0 * s) + 1 if s > 0.0 else 1 for s in (sx, sy))
    out = cv2.GaussianBlur(
        np.asarray(image, np.float32), ksize, sigmaX=max(sx, 1e-3), sigmaY=max(sy, 1e-3),
        borderType=cv2.BORDER_REFLECT_101,
    )  # fmt: skip
    if reference_median is None:
        return out, GrainMatch(rho_x, rho_y, sx, sy)
    shift = reference_median - float(np.median(out))
    out = np.clip(out + np.float32(shift), 0.0, 1.0, dtype=np.float32)
    return out, GrainMatch(rho_x, rho_y, sx, sy, shift)

"""Randomised generic vein phantoms: training frames unlike the forearm simulator's.

The forearm simulator (:mod:`app.imaging.simulator`) renders one anatomy and one probe; a
network trained only on it learns that look (its speckle size, its layers, its flattened
veins beside a round, bright-walled artery) and misses plain dark vessels from other
scanners or simulators. These phantoms widen what training sees (domain randomisation):
each frame draws its own field of view, speckle size and anisotropy, layering, texture,
gain and dynamic range, and a vein of any shape from round to flat, with or without a
bright wall and posterior enhancement; a fifth of the frames have no vein. There is no
artery: telling a vein from an artery is what the forearm simulator's frames teach, and a
second dark vessel here would only blur what these teach (any dark vessel is the vein).
With ``lumen_fill`` > 0 that share of the veins is not anechoic: clutter and side lobes
(few transmit angles, reverberation) fill the lumen to 5-25 dB under the tissue around it,
as other simulators and scanners show them.

Labels follow the simulator's rule, with a margin so that no label here is ambiguous: a
vein is labeled wherever it is drawn, and it is only drawn at least ``RESOLVE_MARGIN``
times the frame's resolvable size high and wide (one output pixel plus the PSF's full
width at half maximum, axially and laterally; the simulator labels from 1x) and at least
``MIN_FULL_HEIGHT_MM`` high. Frames are 70x70 like the simulator's; the mask
is the analytic ellipse sampled at the output pixel centres.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.imaging.dataset import CONDITION_UNKNOWN, NpzStreamWriter, dataset_members, progress_bar
from app.imaging.source import FRAME_SHAPE

#: Smallest full height of a drawn vein (mm): clearly above the resolvable 0.54 mm.
MIN_FULL_HEIGHT_MM = 0.7

#: A drawn vein spans at least this many times (pixel + PSF FWHM) in each direction.
RESOLVE_MARGIN = 1.5

_FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))

#: Share of frames without a vein.
VEIN_FREE_FRACTION = 0.2


@dataclass(frozen=True, slots=True)
class Vessel:
    """An elliptic lumen in mm: centre (lateral x from the image centre, depth z), semi-axes."""

    x_mm: float
    z_mm: float
    half_width_mm: float
    half_height_mm: float

    def radius(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Normalised elliptic radius (< 1 inside)."""
        return np.sqrt(((x - self.x_mm) / self.half_width_mm) ** 2 + ((z - self.z_mm) / self.half_height_mm) ** 2)


def _grid(rows: int, cols: int, depth_mm: float, width_mm: float) -> tuple[np.ndarray, np.ndarray]:
    z = (np.arange(rows) + 0.5)[:, None] * (depth_mm / rows)
    x = (np.arange(cols) + 0.5)[None, :] * (width_mm / cols) - width_mm / 2
    return x, z


def _layers(rng: np.random.Generator, x: np.ndarray, z: np.ndarray, depth_mm: float) -> np.ndarray:
    skin_mm = rng.uniform(0.4, 1.6)
    echo = np.full(np.broadcast(x, z).shape, float(rng.lognormal(0.0, 0.4)))
    bounds = np.sort(rng.uniform(skin_mm + 0.5, depth_mm, size=rng.integers(1, 5)))
    tilt = rng.uniform(-0.15, 0.15, size=bounds.size)
    for b, t in zip(bounds, tilt, strict=True):
        below = z > b + t * x
        echo = np.where(below, float(rng.lognormal(0.0, 0.5)), echo)
        if rng.random() < 0.5:  # a bright fascia line on the boundary
            echo = np.where(np.abs(z - (b + t * x)) < rng.uniform(0.08, 0.3), rng.uniform(2.0, 5.0), echo)
    echo = np.where(z < skin_mm, rng.uniform(1.5, 4.0), echo)
    # Low-frequency texture (muscle fibres, fat lobules).
    sigma_px = rng.uniform(1.0, 6.0)
    field = cv2.GaussianBlur(rng.normal(size=echo.shape).astype(np.float32), (0, 0), sigma_px)
    field /= field.std() + 1e-6
    return echo * np.exp(rng.uniform(0.0, 0.5) * field)


def _place_vein(
    rng: np.random.Generator, depth_mm: float, width_mm: float, min_height_mm: float, min_width_mm: float
) -> Vessel:
    a = max(rng.uniform(0.8, 3.5), min_width_mm / 2)
    b = max(a * rng.uniform(0.25, 1.0), MIN_FULL_HEIGHT_MM / 2, min_height_mm / 2)
    a = min(a, width_mm / 2 - 0.5)
    z = rng.uniform(2.0 + b, max(2.0 + b, min(depth_mm - b - 2.0, 16.0)) + 1e-3)
    x = rng.uniform(-width_mm / 2 + a + 0.3, width_mm / 2 - a - 0.3)
    return Vessel(float(x), float(z), float(a), float(b))


#: Echo of a filled lumen relative to the tissue around it (power): -25 to -5 dB.
LUMEN_FILL_RANGE = (0.0032, 0.32)


def _draw_vessel(
    rng: np.random.Generator,
    echo: np.ndarray,
    v: Vessel,
    x: np.ndarray,
    z: np.ndarray,
    wall_mm: float,
    wall: float,
    fill: float = 0.0,
) -> np.ndarray:
    r = v.radius(x, z)
    inside = r < 1.0
    if wall_mm > 0:
        ring = ~inside & (r < 1.0 + wall_mm / min(v.half_width_mm, v.half_height_mm))
        echo = np.where(ring, echo * wall, echo)
    enhance = rng.uniform(1.0, 1.5)
    if enhance > 1.05:  # posterior enhancement under the low-attenuation lumen
        under = (z > v.z_mm) & (np.abs(x - v.x_mm) < v.half_width_mm) & ~inside
        echo = np.where(under, echo * (1.0 + (enhance - 1.0) * np.exp(-(z - v.z_mm) / 6.0)), echo)
    if fill > 0.0:  # clutter in the lumen: a fraction of the tissue echo around it
        around = (r >= 1.0 + 0.5) & (r < 3.0)
        level = fill * float(np.median(echo[around])) if around.any() else fill
        return np.where(inside, level, echo)
    return np.where(inside, rng.uniform(0.0, 0.004), echo)  # blood: anechoic


def render_phantom(rng: np.random.Generator, lumen_fill: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One phantom frame and its vein mask, both (70, 70) uint8 (mask in {0, 1}).

    ``lumen_fill`` is the probability that the vein's lumen is filled with clutter
    (``LUMEN_FILL_RANGE`` of the tissue echo) instead of anechoic; 0 draws exactly the
    random stream of earlier versions.
    """
    image, mask, _ = render_phantom_with_fill(rng, lumen_fill)
    return image, mask


def render_phantom_with_fill(
    rng: np.random.Generator, lumen_fill: float = 0.0
) -> tuple[np.ndarray, np.ndarray, float | None]:
    """:func:`render_phantom` (the same random stream), with the lumen's fill level.

    The third value is the lumen's echo as a fraction of the tissue's around it (power;
    0.0 for an anechoic lumen), ``None`` for a vein-free frame.
    """
    rows, cols = FRAME_SHAPE
    depth_mm, width_mm = rng.uniform(16.0, 30.0), rng.uniform(10.0, 22.0)
    scale = rng.uniform(1.0, 2.0)  # render finer, then area-average: speckle size varies
    hr, wr = round(rows * scale), round(cols * scale)
    x, z = _grid(hr, wr, depth_mm, width_mm)
    echo = _layers(rng, x, z, depth_mm)
    sigma_z_mm, sigma_x_mm = rng.uniform(0.03, 0.35), rng.uniform(0.05, 0.7)
    vein = None
    if rng.random() >= VEIN_FREE_FRACTION:
        min_h = RESOLVE_MARGIN * (depth_mm / rows + _FWHM_PER_SIGMA * sigma_z_mm)
        min_w = RESOLVE_MARGIN * (width_mm / cols + _FWHM_PER_SIGMA * sigma_x_mm)
        vein = _place_vein(rng, depth_mm, width_mm, min_h, min_w)
    fill = None
    if vein is not None:
        wall_mm = rng.uniform(0.08, 0.3) if rng.random() < 0.6 else 0.0
        wall = rng.uniform(1.3, 3.0)
        fill = 0.0
        if lumen_fill > 0.0 and rng.random() < lumen_fill:
            lo, hi = np.log(LUMEN_FILL_RANGE[0]), np.log(LUMEN_FILL_RANGE[1])
            fill = float(np.exp(rng.uniform(lo, hi)))
        echo = _draw_vessel(rng, echo, vein, x, z, wall_mm, wall, fill)
    # Speckle: complex scatterers, anisotropic Gaussian PSF of random size.
    iq = (rng.normal(size=echo.shape) + 1j * rng.normal(size=echo.shape)) * np.sqrt(echo)
    sz, sx = sigma_z_mm / (depth_mm / hr), sigma_x_mm / (width_mm / wr)  # in render pixels
    if max(sz, sx) > 0.3:
        kz = cv2.getGaussianKernel(2 * math.ceil(3 * sz) + 1, max(sz, 0.3))
        kx = cv2.getGaussianKernel(2 * math.ceil(3 * sx) + 1, max(sx, 0.3))
        norm = math.sqrt(float((kz**2).sum() * (kx**2).sum()))
        iq = (cv2.sepFilter2D(iq.real, -1, kx, kz) + 1j * cv2.sepFilter2D(iq.imag, -1, kx, kz)) / norm
    env = np.abs(iq) * np.exp(-rng.uniform(0.0, 0.08) * z)  # imperfect depth compensation
    env = env + rng.uniform(0.002, 0.02) * np.abs(rng.normal(size=env.shape) + 1j * rng.normal(size=env.shape))
    db = 20.0 * np.log10(env + 1e-6)
    dyn = rng.uniform(30.0, 50.0)
    top = np.percentile(db, rng.uniform(98.0, 99.9))
    img = np.clip((db - (top - dyn)) / dyn, 0.0, 1.0) ** rng.uniform(0.8, 1.25) * 255.0 * rng.uniform(0.6, 1.0)
    img = cv2.resize(img.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA)
    mask = np.zeros(FRAME_SHAPE, np.uint8)
    if vein is not None:
        xo, zo = _grid(rows, cols, depth_mm, width_mm)
        mask = (vein.radius(xo, zo) < 1.0).astype(np.uint8)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), mask, fill


def phantom_dataset(
    out: str | os.PathLike,
    frames: int = 3000,
    seed: int = 0,
    group: int = 30,
    progress: bool = True,
    lumen_fill: float = 0.0,
) -> Path:
    """Write ``frames`` phantom frames as a labeled dataset (the layout of :mod:`app.imaging.dataset`).

    Every ``group`` consecutive frames share a pseudo-volunteer id (``phantom-<i>``), so
    per-volunteer statistics work; condition codes are ``CONDITION_UNKNOWN``. ``lumen_fill``:
    see :func:`render_phantom`.

    Raises
    ------
    ValueError
        On ``frames < 1``, ``group < 1`` or ``lumen_fill`` outside [0, 1].
    SourceError
        If the output cannot be written.
    """
    if frames < 1 or group < 1:
        raise ValueError(f"need frames >= 1 and group >= 1, got {frames} and {group}")
    if not 0.0 <= lumen_fill <= 1.0:
        raise ValueError(f"lumen_fill must lie in [0, 1], got {lumen_fill!r}")
    rng = np.random.default_rng(seed)
    n_groups = math.ceil(frames / group)
    members = dataset_members(frames)
    members["volunteer_names"] = ((n_groups,), np.dtype("<U16"))
    with NpzStreamWriter(out, members) as writer, progress_bar(frames, progress, "phantoms") as bar:
        writer.append("volunteer_names", np.array([f"phantom-{i}" for i in range(n_groups)]))
        for g in range(n_groups):
            k = min(group, frames - g * group)
            pairs = [render_phantom(rng, lumen_fill) for _ in range(k)]
            masks = np.stack([p[1] for p in pairs])
            cents = np.full((k, 2), np.nan, np.float32)
            for i, m in enumerate(masks):
                ys, xs = np.nonzero(m)
                if ys.size:
                    cents[i] = (xs.mean(), ys.mean())
            writer.append("frames", np.stack([p[0] for p in pairs]))
            writer.append("masks", masks)
            writer.append("volunteer", np.full(k, g, np.int32))
            writer.append("labeled", np.ones(k, bool))
            writer.append("centroid_px", cents)
            writer.append("condition", np.full(k, CONDITION_UNKNOWN, np.uint8))
            bar.update(k)
        return writer.finish()

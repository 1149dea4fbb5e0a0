"""Pre-processing and the paper's augmentations (Table II), batched on torch tensors.

Spatial augmentation (applied identically to an image, its mask, and — for mean teacher
— to the teacher's and the student's input):

=====================  =====================================================
resizing               70×70 frames to 64×64 (:func:`resize_frames`)
horizontal flipping    probability 0.5
rotation               uniform in [-15°, 15°]
shearing               uniform in [-15°, 15°] (x shear)
changing aspect ratio  uniform in [-0.01, 0.01]: x scaled by ``1 + a/2``, y by ``1 - a/2``
=====================  =====================================================

Intensity augmentation (student input only), on the 0–255 grey scale as in imgaug,
which the paper's names come from:

=======================  =================================================
adding                   uniform in [-15, 15] grey levels, per image
multiplying              uniform in [0.8, 1.2], per image
dropout                  a fraction uniform in [0, 0.05] of pixels set to 0
contrast normalization   ``(v - 128) * c + 128`` with c uniform in [0.8, 1.2]
=======================  =================================================

Beyond the paper, :data:`ROBUST_RANGES` (``venibot train --augment robust``; the opt-in
``venibot_semi_resnext_unet_robust.safetensors`` was trained with it) widens the gain to [0.6, 1.5] and blurs half of the student's images with a
Gaussian of sigma uniform in [0, 1.2] px (first, as an imaging-system property): frames
from another scanner or simulator have coarser speckle and another gain, and a network
trained on this simulator's speckle alone lost 0.29 DSC on test frames blurred by 1 px.

The spatial warp is kornia's (:func:`kornia.geometry.transform.warp_affine`); the
parameters are sampled here so that they can be replayed (:class:`SpatialParams`) and
inverted (temporal ensembling maps predictions back to the un-augmented frame). Kornia's
``RandomAffine`` has no aspect-ratio term and imgaug semantics for the intensity terms
(additive in grey levels, contrast about mid-grey) are not kornia's, so those few lines
are written here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from app.errors import SegmentationError
from app.segmentation.architecture import INPUT_SIZE_PX
from app.segmentation.view import (  # noqa: F401 - the field of view and the live resize, re-exported
    FIELDS_OF_VIEW,
    SCANNER_SIDE_PX,
    resize_frame,
    view_window,
)

#: Largest blur sigma of the intensity augmentation, px (the kernel spans +-3 sigma).
MAX_BLUR_SIGMA_PX = 3.0


@dataclass(frozen=True, slots=True)
class AugmentRanges:
    """Ranges of Table II; every ``(lo, hi)`` is sampled uniformly.

    Angles in degrees, ``add_grey`` in grey levels of 0–255, the rest unitless.
    """

    flip_probability: float = 0.5
    rotation_deg: tuple[float, float] = (-15.0, 15.0)
    shear_deg: tuple[float, float] = (-15.0, 15.0)
    aspect: tuple[float, float] = (-0.01, 0.01)
    add_grey: tuple[float, float] = (-15.0, 15.0)
    multiply: tuple[float, float] = (0.8, 1.2)
    dropout: tuple[float, float] = (0.0, 0.05)
    contrast: tuple[float, float] = (0.8, 1.2)
    blur_probability: float = 0.0
    blur_sigma_px: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0.0 <= self.flip_probability <= 1.0:
            raise ValueError(f"flip_probability must be in [0, 1], got {self.flip_probability}")
        if not 0.0 <= self.blur_probability <= 1.0:
            raise ValueError(f"blur_probability must be in [0, 1], got {self.blur_probability}")
        names = ("rotation_deg", "shear_deg", "aspect", "add_grey", "multiply", "dropout", "contrast", "blur_sigma_px")
        for name in names:
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"{name} must be a finite (lo, hi) with lo <= hi, got {(lo, hi)}")
        if not 0.0 <= self.dropout[0] <= self.dropout[1] < 1.0:
            raise ValueError(f"dropout fraction must lie in [0, 1), got {self.dropout}")
        if not 0.0 <= self.blur_sigma_px[0] <= self.blur_sigma_px[1] <= MAX_BLUR_SIGMA_PX:
            raise ValueError(f"blur_sigma_px must lie in [0, {MAX_BLUR_SIGMA_PX}], got {self.blur_sigma_px}")

    @property
    def blurs(self) -> bool:
        return self.blur_probability > 0.0 and self.blur_sigma_px[1] > 0.0


#: The paper's Table II.
PAPER_RANGES = AugmentRanges()
#: Table II with a wider gain and a speckle-coarsening blur (see the module docstring).
ROBUST_RANGES = AugmentRanges(multiply=(0.6, 1.5), blur_probability=0.5, blur_sigma_px=(0.0, 1.2))
#: Named augmentation sets (``TrainConfig.augment``, ``venibot train --augment``).
AUGMENTATIONS = {"paper": PAPER_RANGES, "robust": ROBUST_RANGES}


@dataclass(frozen=True, slots=True)
class SpatialParams:
    """Sampled spatial parameters of a batch, each a tensor of shape (B,).

    ``flip`` is bool; angles in degrees; ``aspect`` unitless.
    """

    flip: torch.Tensor
    rotation_deg: torch.Tensor
    shear_deg: torch.Tensor
    aspect: torch.Tensor

    def matrix(self, size_px: int = INPUT_SIZE_PX) -> torch.Tensor:
        """Forward affine maps ``(B, 3, 3)`` in pixel coordinates (source -> destination)."""
        b = self.flip.shape[0]
        c = (size_px - 1) / 2.0
        theta = torch.deg2rad(self.rotation_deg.double())
        shear = torch.tan(torch.deg2rad(self.shear_deg.double()))
        sx = (1.0 + self.aspect.double() / 2.0) * torch.where(self.flip, -1.0, 1.0).double()
        sy = 1.0 - self.aspect.double() / 2.0
        cos, sin = torch.cos(theta), torch.sin(theta)
        # A = R(theta) @ Shear_x @ diag(sx, sy), about the image centre.
        a00 = cos * sx
        a01 = (cos * shear - sin) * sy
        a10 = sin * sx
        a11 = (sin * shear + cos) * sy
        m = torch.zeros(b, 3, 3, dtype=torch.float64)
        m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = a00, a01, a10, a11
        m[:, 0, 2] = c - (a00 * c + a01 * c)
        m[:, 1, 2] = c - (a10 * c + a11 * c)
        m[:, 2, 2] = 1.0
        return m


def _uniform(lo_hi: tuple[float, float], n: int, gen: torch.Generator) -> torch.Tensor:
    lo, hi = lo_hi
    return lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64)


def sample_spatial(n: int, gen: torch.Generator, ranges: AugmentRanges = PAPER_RANGES) -> SpatialParams:
    """Sample spatial parameters for ``n`` images from ``gen`` (deterministic per seed)."""
    return SpatialParams(
        flip=torch.rand(n, generator=gen) < ranges.flip_probability,
        rotation_deg=_uniform(ranges.rotation_deg, n, gen),
        shear_deg=_uniform(ranges.shear_deg, n, gen),
        aspect=_uniform(ranges.aspect, n, gen),
    )


def identity_spatial(n: int) -> SpatialParams:
    """Parameters that leave ``n`` images unchanged."""
    z = torch.zeros(n, dtype=torch.float64)
    return SpatialParams(flip=torch.zeros(n, dtype=torch.bool), rotation_deg=z, shear_deg=z, aspect=z)


def warp(x: torch.Tensor, params: SpatialParams, *, mode: str = "bilinear", inverse: bool = False) -> torch.Tensor:
    """Apply (or undo) the spatial augmentation to a ``(B, C, S, S)`` float batch.

    ``mode="nearest"`` for masks. Out-of-image pixels replicate the border (an ultrasound
    frame has no black surround, and a black corner would look like a vein).
    """
    from kornia.geometry.transform import warp_affine

    if x.ndim != 4 or x.shape[-1] != x.shape[-2]:
        raise SegmentationError(f"warp expects a (B, C, S, S) batch, got {tuple(x.shape)}")
    m = params.matrix(x.shape[-1])
    if inverse:
        m = torch.linalg.inv(m)
    m = m[:, :2].to(dtype=x.dtype if x.is_floating_point() else torch.float32, device=x.device)
    return warp_affine(x, m, dsize=tuple(x.shape[-2:]), mode=mode, padding_mode="border", align_corners=True)


@dataclass(frozen=True, slots=True)
class IntensityParams:
    """Sampled intensity parameters, each (B,): add (grey levels), multiply, dropout, contrast,
    and the blur sigma (px, 0 = none; ``None`` when the set has no blur)."""

    add_grey: torch.Tensor
    multiply: torch.Tensor
    dropout: torch.Tensor
    contrast: torch.Tensor
    blur_sigma_px: torch.Tensor | None = None


def sample_intensity(n: int, gen: torch.Generator, ranges: AugmentRanges = PAPER_RANGES) -> IntensityParams:
    """Sample intensity parameters for ``n`` images."""
    add, mul = _uniform(ranges.add_grey, n, gen), _uniform(ranges.multiply, n, gen)
    drop, con = _uniform(ranges.dropout, n, gen), _uniform(ranges.contrast, n, gen)
    blur = None
    if ranges.blurs:  # drawn only then: the paper's set keeps its random stream
        on = torch.rand(n, generator=gen, dtype=torch.float64) < ranges.blur_probability
        blur = torch.where(on, _uniform(ranges.blur_sigma_px, n, gen), 0.0)
    return IntensityParams(add_grey=add, multiply=mul, dropout=drop, contrast=con, blur_sigma_px=blur)


def gaussian_blur(x: torch.Tensor, sigma_px: torch.Tensor) -> torch.Tensor:
    """Blur each image of a ``(B, 1, H, W)`` batch with its own Gaussian sigma (px; 0 = unchanged)."""
    if x.ndim != 4 or x.shape[1] != 1 or sigma_px.shape != (x.shape[0],):
        raise SegmentationError(f"gaussian_blur expects (B, 1, H, W) and (B,) sigmas, got {tuple(x.shape)}")
    radius = max(1, math.ceil(3.0 * float(sigma_px.max())))
    t = torch.arange(-radius, radius + 1, dtype=torch.float64)
    s = sigma_px.double().clamp_min(1e-6).view(-1, 1)
    k = torch.exp(-0.5 * (t / s) ** 2)
    k = (k / k.sum(1, keepdim=True)).to(dtype=x.dtype, device=x.device)  # (B, K); sigma 0 -> a delta
    b, _, h, w = x.shape
    y = F.pad(x.reshape(1, b, h, w), (radius, radius, radius, radius), mode="reflect")
    y = F.conv2d(y, k.view(b, 1, 1, -1), groups=b)
    y = F.conv2d(y, k.view(b, 1, -1, 1), groups=b)
    return y.reshape(b, 1, h, w)


def intensity(x: torch.Tensor, params: IntensityParams, gen: torch.Generator) -> torch.Tensor:
    """Apply the intensity augmentation to a ``(B, 1, S, S)`` batch in [0, 1]; result in [0, 1].

    Order as in an imgaug pipeline: (blur,) add, multiply, dropout, contrast normalisation.
    """
    if x.ndim != 4:
        raise SegmentationError(f"intensity expects a (B, C, H, W) batch, got {tuple(x.shape)}")

    def col(t: torch.Tensor) -> torch.Tensor:
        return t.to(dtype=x.dtype, device=x.device).view(-1, 1, 1, 1)

    if params.blur_sigma_px is not None and bool((params.blur_sigma_px > 0).any()):
        x = gaussian_blur(x, params.blur_sigma_px)
    v = x * 255.0
    v = (v + col(params.add_grey)).clamp(0.0, 255.0)
    v = (v * col(params.multiply)).clamp(0.0, 255.0)
    keep = torch.rand(x.shape, generator=gen, dtype=torch.float64).to(device=x.device) >= col(params.dropout)
    v = v * keep.to(v.dtype)
    v = ((v - 128.0) * col(params.contrast) + 128.0).clamp(0.0, 255.0)
    return v / 255.0


def resize_frames(frames: np.ndarray | torch.Tensor, size_px: int = INPUT_SIZE_PX, view: str = "full") -> torch.Tensor:
    """Frames ``(N, H, W)`` uint8 (or float in [0, 255]) to a ``(N, 1, size, size)`` float32 batch in [0, 1].

    The field of view ``view`` (:data:`FIELDS_OF_VIEW`) of each frame, bilinear with
    anti-aliasing; NaN/inf pixels become 0 (the post-processing rejects such frames;
    training data is checked by the dataset reader).

    Raises
    ------
    SegmentationError
        If ``frames`` is not 3-D or ``view`` unknown.
    """
    t = torch.as_tensor(np.asarray(frames) if not isinstance(frames, torch.Tensor) else frames)
    if t.ndim != 3:
        raise SegmentationError(f"frames must be (N, H, W) grey images, got shape {tuple(t.shape)}")
    rows, cols = view_window(tuple(t.shape[-2:]), view, size_px)
    t = t[:, rows, cols]
    t = torch.nan_to_num(t.float(), nan=0.0, posinf=255.0, neginf=0.0).unsqueeze(1) / 255.0
    if t.shape[-2:] != (size_px, size_px):
        t = F.interpolate(t, size=(size_px, size_px), mode="bilinear", align_corners=False, antialias=True)
    return t.clamp(0.0, 1.0).contiguous()


def resize_masks(
    masks: np.ndarray | torch.Tensor, size_px: int = INPUT_SIZE_PX, soft: bool = True, view: str = "full"
) -> torch.Tensor:
    """Masks ``(N, H, W)`` in {0, 1} to ``(N, 1, size, size)`` float32 targets (field of view ``view``).

    ``soft=True`` (default) resamples exactly like the images (bilinear, anti-aliased), so
    a boundary pixel of the 64×64 target holds the vein's share of it. Trained on such
    targets the network's probabilities upsample back to the 70×70 frame accurately: a
    perfect soft target reproduces the 70×70 mask with DSC 0.98 (hard 64×64 targets: 0.87)
    on the simulated validation set. ``soft=False`` gives {0, 1} (share >= 0.5).
    """
    t = torch.as_tensor(np.asarray(masks) if not isinstance(masks, torch.Tensor) else masks)
    if t.ndim != 3:
        raise SegmentationError(f"masks must be (N, H, W), got shape {tuple(t.shape)}")
    rows, cols = view_window(tuple(t.shape[-2:]), view, size_px)
    t = (t[:, rows, cols] > 0).float().unsqueeze(1)
    if t.shape[-2:] != (size_px, size_px):
        t = F.interpolate(t, size=(size_px, size_px), mode="bilinear", align_corners=False, antialias=True)
        t = t.clamp(0.0, 1.0) if soft else (t >= 0.5).float()
    return t.contiguous()


def upsample_probabilities(prob: torch.Tensor, shape_px: tuple[int, int]) -> torch.Tensor:
    """Vein probabilities ``(N, S, S)`` back to the frame size ``(N, H, W)`` (bilinear)."""
    return F.interpolate(prob.unsqueeze(1).float(), size=shape_px, mode="bilinear", align_corners=False)[:, 0]

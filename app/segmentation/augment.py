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

The spatial warp is kornia's (:func:`kornia.geometry.transform.warp_affine`); the
parameters are sampled here so that they can be replayed (:class:`SpatialParams`) and
inverted (temporal ensembling maps predictions back to the un-augmented frame). Kornia's
``RandomAffine`` has no aspect-ratio term and imgaug semantics for the intensity terms
(additive in grey levels, contrast about mid-grey) are not kornia's, so those few lines
are written here.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from app.errors import SegmentationError
from app.segmentation.model import INPUT_SIZE_PX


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

    def __post_init__(self) -> None:
        if not 0.0 <= self.flip_probability <= 1.0:
            raise ValueError(f"flip_probability must be in [0, 1], got {self.flip_probability}")
        for name in ("rotation_deg", "shear_deg", "aspect", "add_grey", "multiply", "dropout", "contrast"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"{name} must be a finite (lo, hi) with lo <= hi, got {(lo, hi)}")
        if not 0.0 <= self.dropout[0] <= self.dropout[1] < 1.0:
            raise ValueError(f"dropout fraction must lie in [0, 1), got {self.dropout}")


#: The paper's Table II.
PAPER_RANGES = AugmentRanges()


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
    """Sampled intensity parameters, each (B,): add (grey levels), multiply, dropout, contrast."""

    add_grey: torch.Tensor
    multiply: torch.Tensor
    dropout: torch.Tensor
    contrast: torch.Tensor


def sample_intensity(n: int, gen: torch.Generator, ranges: AugmentRanges = PAPER_RANGES) -> IntensityParams:
    """Sample intensity parameters for ``n`` images."""
    return IntensityParams(
        add_grey=_uniform(ranges.add_grey, n, gen),
        multiply=_uniform(ranges.multiply, n, gen),
        dropout=_uniform(ranges.dropout, n, gen),
        contrast=_uniform(ranges.contrast, n, gen),
    )


def intensity(x: torch.Tensor, params: IntensityParams, gen: torch.Generator) -> torch.Tensor:
    """Apply the intensity augmentation to a ``(B, 1, S, S)`` batch in [0, 1]; result in [0, 1].

    Order as in an imgaug pipeline: add, multiply, dropout, contrast normalisation.
    """
    if x.ndim != 4:
        raise SegmentationError(f"intensity expects a (B, C, H, W) batch, got {tuple(x.shape)}")

    def col(t: torch.Tensor) -> torch.Tensor:
        return t.to(dtype=x.dtype, device=x.device).view(-1, 1, 1, 1)

    v = x * 255.0
    v = (v + col(params.add_grey)).clamp(0.0, 255.0)
    v = (v * col(params.multiply)).clamp(0.0, 255.0)
    keep = torch.rand(x.shape, generator=gen, dtype=torch.float64).to(device=x.device) >= col(params.dropout)
    v = v * keep.to(v.dtype)
    v = ((v - 128.0) * col(params.contrast) + 128.0).clamp(0.0, 255.0)
    return v / 255.0


def resize_frames(frames: np.ndarray | torch.Tensor, size_px: int = INPUT_SIZE_PX) -> torch.Tensor:
    """Frames ``(N, H, W)`` uint8 (or float in [0, 255]) to a ``(N, 1, size, size)`` float32 batch in [0, 1].

    Bilinear with anti-aliasing; NaN/inf pixels become 0 (the post-processing rejects such
    frames; training data is checked by the dataset reader).

    Raises
    ------
    SegmentationError
        If ``frames`` is not 3-D.
    """
    t = torch.as_tensor(np.asarray(frames) if not isinstance(frames, torch.Tensor) else frames)
    if t.ndim != 3:
        raise SegmentationError(f"frames must be (N, H, W) grey images, got shape {tuple(t.shape)}")
    t = torch.nan_to_num(t.float(), nan=0.0, posinf=255.0, neginf=0.0).unsqueeze(1) / 255.0
    if t.shape[-2:] != (size_px, size_px):
        t = F.interpolate(t, size=(size_px, size_px), mode="bilinear", align_corners=False, antialias=True)
    return t.clamp(0.0, 1.0).contiguous()


#: Largest frame side resampled by matrix products (its identity image is side² floats).
_MAX_MATRIX_SIDE_PX = 2048


@functools.lru_cache(maxsize=16)
def _resize_matrix(n_in: int, n_out: int) -> np.ndarray:
    # The (n_out, n_in) matrix R with resize(X) = R_h X R_w^T: F.interpolate of an identity
    # image along its rows only gives R itself.
    eye = torch.eye(n_in, dtype=torch.float64)[None, None]
    out = F.interpolate(eye, size=(n_out, n_in), mode="bilinear", align_corners=False, antialias=True)
    return np.ascontiguousarray(out[0, 0].numpy(), dtype=np.float32)


def resize_frame(grey: np.ndarray, size_px: int = INPUT_SIZE_PX) -> np.ndarray:
    """One finite grey frame ``(H, W)`` (0-255) to a ``(1, 1, size, size)`` float32 batch in [0, 1].

    The same map as :func:`resize_frames` (anti-aliased bilinear is separable and linear,
    so it is two small matrix products), without torch's thread pool on the live path.
    """
    g = np.asarray(grey, np.float32)
    if g.ndim != 2:
        raise SegmentationError(f"frame must be an (H, W) grey image, got shape {g.shape}")
    h, w = g.shape
    if max(h, w) > _MAX_MATRIX_SIDE_PX:  # the identity image would be large: resample in torch
        return resize_frames(g[None], size_px).numpy()
    if (h, w) != (size_px, size_px):
        g = _resize_matrix(h, size_px) @ g @ _resize_matrix(w, size_px).T
    return np.clip(g * np.float32(1.0 / 255.0), 0.0, 1.0, dtype=np.float32)[None, None]


def resize_masks(masks: np.ndarray | torch.Tensor, size_px: int = INPUT_SIZE_PX, soft: bool = True) -> torch.Tensor:
    """Masks ``(N, H, W)`` in {0, 1} to ``(N, 1, size, size)`` float32 targets.

    ``soft=True`` (default) resamples exactly like the images (bilinear, anti-aliased), so
    a boundary pixel of the 64×64 target holds the vein's share of it. Trained on such
    targets the network's probabilities upsample back to the 70×70 frame accurately: a
    perfect soft target reproduces the 70×70 mask with DSC 0.98 (hard 64×64 targets: 0.87)
    on the simulated validation set. ``soft=False`` gives {0, 1} (share >= 0.5).
    """
    t = torch.as_tensor(np.asarray(masks) if not isinstance(masks, torch.Tensor) else masks)
    if t.ndim != 3:
        raise SegmentationError(f"masks must be (N, H, W), got shape {tuple(t.shape)}")
    t = (t > 0).float().unsqueeze(1)
    if t.shape[-2:] != (size_px, size_px):
        t = F.interpolate(t, size=(size_px, size_px), mode="bilinear", align_corners=False, antialias=True)
        t = t.clamp(0.0, 1.0) if soft else (t >= 0.5).float()
    return t.contiguous()


def upsample_probabilities(prob: torch.Tensor, shape_px: tuple[int, int]) -> torch.Tensor:
    """Vein probabilities ``(N, S, S)`` back to the frame size ``(N, H, W)`` (bilinear)."""
    return F.interpolate(prob.unsqueeze(1).float(), size=shape_px, mode="bilinear", align_corners=False)[:, 0]

"""Losses of semi-ResNeXt-Unet training.

The network outputs two-channel logits; the vein probability is the softmax's channel 1.
With two classes the binary cross-entropy of that probability equals the two-class
cross-entropy, which is what :func:`bce_loss` computes (stable in log space).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from app.errors import SegmentationError

#: Focal loss focusing parameter γ (Lin et al. 2017, their default).
FOCAL_GAMMA = 2.0


def _check(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    if logits.ndim != 4 or logits.shape[1] != 2:
        raise SegmentationError(f"logits must be (B, 2, H, W), got {tuple(logits.shape)}")
    if target.ndim == 4:
        target = target[:, 0]
    if target.shape != (logits.shape[0], *logits.shape[2:]):
        raise SegmentationError(f"target shape {tuple(target.shape)} does not match logits {tuple(logits.shape)}")
    return target


def bce_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean binary cross-entropy of the vein probability against a {0, 1} (or soft) target.

    Parameters
    ----------
    logits : (B, 2, H, W)
    target : (B, H, W) or (B, 1, H, W), values in [0, 1]
    """
    target = _check(logits, target).float()
    logp = F.log_softmax(logits.float(), dim=1)
    return -(target * logp[:, 1] + (1.0 - target) * logp[:, 0]).mean()


def focal_loss(
    logits: torch.Tensor, target: torch.Tensor, gamma: float = FOCAL_GAMMA, alpha: float | None = None
) -> torch.Tensor:
    """Mean focal loss ``-α_t (1 - p_t)^γ log p_t`` (Lin et al. 2017) over pixels.

    ``p_t`` is the probability given to the true class. ``alpha`` (weight of the vein
    class, ``1 - alpha`` for background) is off by default. A soft target interpolates
    the two class terms.
    """
    target = _check(logits, target).float()
    logp = F.log_softmax(logits.float(), dim=1)
    p = logp.exp()
    term1 = -((1.0 - p[:, 1]) ** gamma) * logp[:, 1]
    term0 = -((1.0 - p[:, 0]) ** gamma) * logp[:, 0]
    if alpha is not None:
        term1, term0 = alpha * term1, (1.0 - alpha) * term0
    return (target * term1 + (1.0 - target) * term0).mean()


def detection_loss(logits: torch.Tensor, target: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Frame-level detection loss: does the frame hold a vein at all?

    Binary cross-entropy (with logits) of each image's **highest** vein logit margin
    ``max(l_vein - l_background)`` against its highest target value (1 for a frame with a
    vein, 0 for a vein-free one; soft targets give a soft label). The pixel losses hardly
    notice a false blob of a few pixels on a vein-free frame, or a thin vein left out,
    though either flips the frame's verdict; this term charges the whole frame for it.
    The gradient reaches the arg-max pixel of each image. ``reduction="none"`` gives one
    value per image, shape (B,).
    """
    if reduction not in ("mean", "none"):
        raise SegmentationError(f"reduction must be 'mean' or 'none', got {reduction!r}")
    target = _check(logits, target).float()
    margin = (logits[:, 1].float() - logits[:, 0].float()).flatten(1).amax(1)
    present = target.flatten(1).amax(1).clamp(0.0, 1.0)
    return F.binary_cross_entropy_with_logits(margin, present, reduction=reduction)


def consistency_mse(student_logits: torch.Tensor, target_prob: torch.Tensor) -> torch.Tensor:
    """Mean squared error between the student's vein probability and a target probability map.

    ``target_prob`` (teacher output, ensemble target) is detached: no gradient flows into it.
    """
    if student_logits.ndim != 4 or student_logits.shape[1] != 2:
        raise SegmentationError(f"logits must be (B, 2, H, W), got {tuple(student_logits.shape)}")
    p = torch.softmax(student_logits.float(), dim=1)[:, 1]
    if target_prob.ndim == 4:
        target_prob = target_prob[:, 0]
    if target_prob.shape != p.shape:
        raise SegmentationError(f"target shape {tuple(target_prob.shape)} differs from prediction {tuple(p.shape)}")
    return F.mse_loss(p, target_prob.detach().float())


def combined_loss(
    sup: torch.Tensor, semi: torch.Tensor, n_labeled: int, n_unlabeled: int, lambda1: float, lambda2: float
) -> torch.Tensor:
    """The paper's total loss ``(λ1·M·L_sup + λ2·N·L_semi) / (M + N)``.

    ``M`` and ``N`` are the numbers of labeled and unlabeled images in the batch.

    Raises
    ------
    SegmentationError
        If ``M + N`` is 0 or either count is negative.
    """
    if n_labeled < 0 or n_unlabeled < 0 or n_labeled + n_unlabeled == 0:
        raise SegmentationError(f"need M >= 0, N >= 0 and M + N > 0 images, got M={n_labeled}, N={n_unlabeled}")
    return (lambda1 * n_labeled * sup + lambda2 * n_unlabeled * semi) / (n_labeled + n_unlabeled)

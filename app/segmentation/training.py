"""Training of semi-ResNeXt-Unet and the paper's baselines, headless and resumable.

Methods (:class:`Method`):

``supervised``
    Labeled frames only. BCE at ``lr_bce`` (1e-3) first, then focal loss at ``lr_focal``
    (5e-4). The switch happens at iteration ``switch_iter`` or, if ``switch_dsc`` is set,
    as soon as the validation DSC reaches it, whichever comes first.
``mean_teacher`` (semi-ResNeXt-Unet)
    Student and teacher start from the supervised model. Focal loss on labeled frames;
    for unlabeled frames, one spatial augmentation is applied, the teacher (eval mode, no
    gradient) sees it as is, the student sees it with intensity augmentation on top, and
    the MSE between their vein probabilities is the semi-supervised loss. Total loss
    ``(λ1·M·L_sup + λ2·N·L_semi)/(M+N)`` with M, N the numbers of labeled and unlabeled
    images available (the paper's definition). After each step
    ``θ_T ← α θ_T + (1 − α) θ_S``; BN running statistics follow the same average and
    ``num_batches_tracked`` is copied. The better of teacher and student on validation is
    kept; both are saved.
``pseudo_label``
    Hard pseudo masks of the unlabeled frames (probability >= 0.5) from the initial
    (supervised) model, once; then focal loss on labeled and pseudo-labeled frames, same
    total formula.
``pi_model`` (Laine & Aila 2017)
    One network, two passes with the same spatial and two independent intensity
    augmentations; MSE between the two probabilities (gradient through both).
``temporal_ensemble`` (Laine & Aila 2017)
    Per-unlabeled-frame ensemble ``Z ← α_TE Z + (1 − α_TE) z`` updated after every
    epoch over the unlabeled set; the target is ``Z / (1 − α_TE^t)``. Predictions are
    mapped back to the un-augmented frame (inverse warp) before they enter Z, and the
    target is warped with the batch's spatial parameters. Z starts from the initial
    model's predictions (t = 1) rather than zeros so that a short budget still has a
    meaningful target.

All semi-supervised methods start from the same supervised model, use Adam at
``lr_focal`` and the same number of iterations (``budget_iters``): the comparison is at
equal budget.

Training uses ``torch.autocast("cpu", bfloat16)`` and ``channels_last`` when
``TrainConfig.bf16`` and the CPU runs bf16 natively (AVX-512 BF16 / AMX; float32 on
others, where emulated bf16 is many times slower). Every random draw comes from one
``torch.Generator`` per rank seeded from ``seed``; its state is in the checkpoint, so a
resumed run takes the same next step as an uninterrupted one.

Under ``torchrun`` (``RANK``/``WORLD_SIZE`` set) the student is wrapped in
DistributedDataParallel (gloo on CPU, nccl on CUDA); each rank draws its own batches,
gradients are averaged, rank 0 evaluates, logs and writes files. At the end the ranks'
parameter checksums are compared and a mismatch raises.
"""

from __future__ import annotations

import copy
import csv
import enum
import hashlib
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from app.errors import SegmentationError, WeightsError
from app.segmentation import augment as aug
from app.segmentation.cpu import native_bf16
from app.segmentation.losses import bce_loss, combined_loss, consistency_mse, detection_loss, focal_loss
from app.segmentation.model import SemiResNeXtUnet, build_model, vein_probability
from app.segmentation.weights import save_weights

log = logging.getLogger(__name__)

#: Checkpoint format version (bumped when the dict layout changes).
CHECKPOINT_VERSION = 1


class Method(enum.Enum):
    """Training methods of the paper's comparison."""

    SUPERVISED = "supervised"
    MEAN_TEACHER = "mean_teacher"
    PSEUDO_LABEL = "pseudo_label"
    PI_MODEL = "pi_model"
    TEMPORAL_ENSEMBLE = "temporal_ensemble"

    @property
    def semi(self) -> bool:
        return self is not Method.SUPERVISED


#: Validation scores that rank checkpoints (``TrainConfig.select``).
SELECT_CHOICES = ("dice", "frame_dice")

#: Where ``TrainConfig.anneal_iters`` ends, as a fraction of ``lr_focal``.
ANNEAL_FLOOR = 0.01


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """Hyper-parameters of one training run.

    Attributes
    ----------
    method : Method
    budget_iters : int
        Optimizer steps (per rank under DDP).
    batch_size : int
        Labeled images per step (8 in the paper).
    unlabeled_batch_size : int
        Unlabeled images per step for the semi-supervised methods.
    lr_bce, lr_focal : float
        Adam learning rates of the BCE and the focal phases.
    anneal_iters : int
        Anneal the focal / semi-supervised lr over the last this many iterations by a half
        cosine down to ``ANNEAL_FLOOR`` of ``lr_focal``; 0 (default) keeps the paper's
        constant lr.
    switch_iter : int | None
        Supervised: iteration at which BCE gives way to focal loss; ``None`` = half the budget.
    switch_dsc : float | None
        Supervised: switch earlier once the validation DSC reaches this value.
    eval_every : int
        Validate every this many iterations (and at the end); 0 = only at the end.
    checkpoint_every : int
        Write the resumable checkpoint every this many iterations (and at the end).
    ema_alpha : float
        Mean-teacher α of ``θ_T ← α θ_T + (1 − α) θ_S``.
    lambda1, lambda2 : float
        Weights of the supervised and semi-supervised losses. ``lambda2 = 0`` keeps every
        other part of a semi-supervised method (the unlabeled batch through the network,
        the teacher, the selection) and drops only its unlabeled-data term: an ablation.
    te_alpha : float
        Temporal-ensemble accumulation momentum (0.6 in Laine & Aila).
    pseudo_threshold : float
        Probability above which a pseudo-label pixel is vein.
    augment : str
        Augmentation set, a key of ``augment.AUGMENTATIONS``: ``"paper"`` (Table II, the
        default) or ``"robust"`` (wider gain and a speckle-coarsening blur; the shipped default
        weights were trained with it).
    detect_weight : float
        Weight of :func:`~app.segmentation.losses.detection_loss` added to the supervised
        (focal) term on labeled frames; 0 (default) is the paper's loss. Not during BCE.
    select : str
        How validation ranks checkpoints (and teacher against student): ``"dice"`` (default,
        the paper's: DSC over vein frames, a missed frame counting 0) or ``"frame_dice"``
        (the same mean over *all* frames, a vein-free frame counting 1 when nothing is
        predicted and 0 otherwise, so false positives cost too).
    hard_fraction : float
        Share of each labeled batch drawn by **hardness** instead of uniformly: with
        probability proportional to each labeled frame's last detection loss
        (:func:`~app.segmentation.losses.detection_loss` of its last visit; unvisited frames
        count ``log 2``, an undecided verdict). 0 (default) samples uniformly, the paper's.
        Frames whose verdict flips (a thin vein missed, a speck on a vein-free frame) come
        back more often. Each DDP rank keeps its own record.
    rampup_iters : int
        Semi-supervised methods: ramp ``λ2`` up over the first this many iterations along
        Laine & Aila's Gaussian ``exp(-5 (1 - t/T)^2)`` (their Π-model and temporal
        ensemble ramp the unsupervised weight so that early, unreliable targets do not
        dominate). 0 (default) keeps the paper's constant ``λ2``.
    seed : int
    bf16 : bool
        bfloat16 autocast and channels_last on the CPU, where it runs bf16 natively
        (:func:`app.segmentation.cpu.native_bf16`); elsewhere float32, with a log line.
    """

    method: Method
    budget_iters: int
    batch_size: int = 8
    unlabeled_batch_size: int = 8
    lr_bce: float = 1e-3
    lr_focal: float = 5e-4
    anneal_iters: int = 0
    switch_iter: int | None = None
    switch_dsc: float | None = None
    eval_every: int = 100
    checkpoint_every: int = 50
    ema_alpha: float = 0.99
    lambda1: float = 1.0
    lambda2: float = 1.0
    te_alpha: float = 0.6
    pseudo_threshold: float = 0.5
    augment: str = "paper"
    detect_weight: float = 0.0
    select: str = "dice"
    hard_fraction: float = 0.0
    rampup_iters: int = 0
    seed: int = 0
    bf16: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.method, Method):
            raise ValueError(f"method must be a Method, got {self.method!r}")
        for name in ("budget_iters", "batch_size", "unlabeled_batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.augment not in aug.AUGMENTATIONS:
            raise ValueError(f"augment must be one of {sorted(aug.AUGMENTATIONS)}, got {self.augment!r}")
        if not (math.isfinite(self.detect_weight) and self.detect_weight >= 0.0):
            raise ValueError(f"detect_weight must be a finite number >= 0, got {self.detect_weight}")
        if not (math.isfinite(self.lambda1) and self.lambda1 > 0.0):
            raise ValueError(f"lambda1 must be a finite number > 0, got {self.lambda1}")
        if not (math.isfinite(self.lambda2) and self.lambda2 >= 0.0):
            raise ValueError(f"lambda2 must be a finite number >= 0, got {self.lambda2}")
        if not (math.isfinite(self.hard_fraction) and 0.0 <= self.hard_fraction <= 1.0):
            raise ValueError(f"hard_fraction must lie in [0, 1], got {self.hard_fraction}")
        if self.select not in SELECT_CHOICES:
            raise ValueError(f"select must be one of {SELECT_CHOICES}, got {self.select!r}")
        if not 0 <= self.anneal_iters <= self.budget_iters:
            raise ValueError(f"anneal_iters must lie in [0, budget_iters], got {self.anneal_iters}")
        if not 0 <= self.rampup_iters <= self.budget_iters:
            raise ValueError(f"rampup_iters must lie in [0, budget_iters], got {self.rampup_iters}")
        if self.eval_every < 0 or self.checkpoint_every < 1:
            raise ValueError("eval_every must be >= 0 and checkpoint_every >= 1")
        for name in ("lr_bce", "lr_focal"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
        for name in ("ema_alpha", "te_alpha", "pseudo_threshold"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must lie in [0, 1), got {getattr(self, name)}")
        if self.switch_iter is not None and self.switch_iter < 0:
            raise ValueError(f"switch_iter must be >= 0, got {self.switch_iter}")
        if self.switch_dsc is not None and not 0.0 < self.switch_dsc <= 1.0:
            raise ValueError(f"switch_dsc must lie in (0, 1], got {self.switch_dsc}")

    def focal_lr(self, iteration: int) -> float:
        """The focal / semi-supervised lr of the step that starts at ``iteration``."""
        start = self.budget_iters - self.anneal_iters
        if iteration < start:
            return self.lr_focal
        t = (iteration - start + 1) / self.anneal_iters
        return self.lr_focal * (ANNEAL_FLOOR + (1.0 - ANNEAL_FLOOR) * 0.5 * (1.0 + math.cos(math.pi * t)))

    def semi_weight(self, iteration: int) -> float:
        """``λ2`` of the step that starts at ``iteration`` (ramped up over ``rampup_iters``)."""
        if iteration >= self.rampup_iters:
            return self.lambda2
        t = iteration / self.rampup_iters
        return self.lambda2 * math.exp(-5.0 * (1.0 - t) ** 2)

    @property
    def effective_switch_iter(self) -> int:
        return self.budget_iters // 2 if self.switch_iter is None else self.switch_iter

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["method"] = self.method.value
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        d["method"] = Method(d["method"])
        return cls(**d)


@dataclass(frozen=True, slots=True)
class TrainData:
    """Training and validation arrays.

    Attributes
    ----------
    labeled_frames : (M, H, W) uint8
    labeled_masks : (M, H, W) uint8 in {0, 1}
    unlabeled_frames : (N, H, W) uint8 (may be empty for ``supervised``)
    val_frames, val_masks : (V, H, W) uint8, optional
        Validation set; without it the labeled training frames (un-augmented) are used.
    val_groups : (V,) optional
        Volunteer id of each validation frame.
    """

    labeled_frames: np.ndarray
    labeled_masks: np.ndarray
    unlabeled_frames: np.ndarray
    val_frames: np.ndarray | None = None
    val_masks: np.ndarray | None = None
    val_groups: np.ndarray | None = None

    def __post_init__(self) -> None:
        lf, lm, uf = self.labeled_frames, self.labeled_masks, self.unlabeled_frames
        if lf.ndim != 3 or lf.shape != lm.shape or lf.shape[0] == 0:
            raise SegmentationError(
                f"labeled frames and masks must be equal (M, H, W) arrays with M >= 1, got {lf.shape} and {lm.shape}"
            )
        if uf.ndim != 3 or (uf.shape[0] and uf.shape[1:] != lf.shape[1:]):
            raise SegmentationError(f"unlabeled frames must be (N, H, W) like the labeled ones, got {uf.shape}")
        for name in ("labeled_frames", "unlabeled_frames", "val_frames"):
            a = getattr(self, name)
            if a is not None and a.size and not np.isfinite(a.astype(np.float64, copy=False)).all():
                raise SegmentationError(f"{name} contain NaN/inf pixels; clean the dataset before training")
        if not np.isin(lm, (0, 1)).all():
            raise SegmentationError("labeled masks must hold only 0 and 1")
        if (self.val_frames is None) != (self.val_masks is None):
            raise SegmentationError("give both val_frames and val_masks, or neither")
        if self.val_frames is not None and self.val_frames.shape != self.val_masks.shape:
            raise SegmentationError(f"val frames {self.val_frames.shape} and masks {self.val_masks.shape} differ")

    def validation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        if self.val_frames is not None:
            return self.val_frames, self.val_masks, self.val_groups
        return self.labeled_frames, self.labeled_masks, None


@dataclass(frozen=True, slots=True)
class TrainProgress:
    """Snapshot a view or a log can observe after each step."""

    method: str
    iteration: int
    budget_iters: int
    loss: float
    phase: str  # "bce" | "focal" | method name
    step_time_s: float
    last_val: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class TrainResult:
    """Outcome of :meth:`Trainer.run`.

    ``models`` maps role to the kept state dict (``model``; or ``teacher`` and ``student``),
    ``primary`` is the role chosen on validation, ``val`` the last validation per role,
    ``bf16`` whether bfloat16 autocast ran (requested and native on this CPU).
    """

    method: Method
    models: dict
    primary: str
    val: dict
    iterations: int
    wall_s: float
    weights_path: str | None
    param_checksums: list
    bf16: bool = False


# --------------------------------------------------------------------------- evaluation


def predict_probabilities(
    model: nn.Module, frames: np.ndarray, batch_size: int = 64, device: str | torch.device = "cpu"
) -> np.ndarray:
    """Vein probabilities at the frame size, ``(N, H, W)`` float32, eval mode, no gradient."""
    was_training = model.training
    model.eval()
    out = []
    shape = tuple(frames.shape[1:])
    with torch.no_grad():
        for i in range(0, frames.shape[0], batch_size):
            x = aug.resize_frames(frames[i : i + batch_size]).to(device)
            p = vein_probability(model(x))
            out.append(aug.upsample_probabilities(p, shape).cpu().numpy())
    model.train(was_training)
    return np.concatenate(out) if out else np.zeros((0, *shape), np.float32)


def evaluate_model(
    model: nn.Module,
    frames: np.ndarray,
    masks: np.ndarray,
    groups: np.ndarray | None = None,
    device: str | torch.device = "cpu",
    probabilities: np.ndarray | None = None,
    postprocess_config=None,
):
    """Post-process (paper chain) and score a model on labeled frames.

    ``postprocess_config`` (a :class:`~app.segmentation.postprocess.PostprocessConfig`)
    defaults to the shipped one.

    Returns
    -------
    (Evaluation, pred_masks) : app.segmentation.metrics.Evaluation and ``(N, H, W)`` uint8
    """
    from app.segmentation.metrics import evaluate
    from app.segmentation.postprocess import DEFAULT_CONFIG, postprocess

    cfg = DEFAULT_CONFIG if postprocess_config is None else postprocess_config
    prob = predict_probabilities(model, frames, device=device) if probabilities is None else probabilities
    pred = np.zeros(prob.shape, np.uint8)
    for i in range(prob.shape[0]):
        pred[i] = postprocess(prob[i], cfg).mask
    return evaluate(pred, masks, groups=groups), pred


def _val_summary(ev) -> dict:
    o = ev.overall
    return {
        "dice": o.dice.mean,
        "failure_rate": o.failure_rate,
        "centroid_error_px": o.centroid_error_px.mean,
        "centroid_error_detected_px": o.centroid_error_detected_px.mean,
        "false_positive_rate": o.false_positive_rate,
        "n_vein_frames": o.n_vein_frames,
        "n_vein_free_frames": o.n_vein_free_frames,
    }


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)


def frame_dice(summary: dict) -> float:
    """Mean per-frame DSC over all frames of a validation summary; NaN without frames.

    A vein frame scores its DSC (0 when missed), a vein-free frame 1 when nothing is
    predicted and 0 otherwise.
    """
    n_vein, n_free = summary.get("n_vein_frames", 0), summary.get("n_vein_free_frames", 0)
    total = 0.0
    if n_vein:
        if not _finite(summary.get("dice")):
            return math.nan
        total += n_vein * summary["dice"]
    if n_free:
        if not _finite(summary.get("false_positive_rate")):
            return math.nan
        total += n_free * (1.0 - summary["false_positive_rate"])
    return total / (n_vein + n_free) if n_vein + n_free else math.nan


def _score(summary: dict, select: str = "dice") -> float:
    # Selection criterion (TrainConfig.select); NaN (nothing to score) is worst.
    d = frame_dice(summary) if select == "frame_dice" else summary.get("dice", math.nan)
    return -1.0 if not _finite(d) else float(d)


# --------------------------------------------------------------------------- helpers


def _dist():
    import torch.distributed as dist

    return dist if dist.is_available() and dist.is_initialized() else None


def init_distributed(device: str) -> tuple[int, int]:
    """Join the process group when launched by torchrun; returns (rank, world_size)."""
    import torch.distributed as dist

    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        return 0, 1
    if not dist.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        from datetime import timedelta

        dist.init_process_group(backend=backend, timeout=timedelta(seconds=300))
    return dist.get_rank(), dist.get_world_size()


def param_checksum(model: nn.Module) -> str:
    """SHA-256 (16 hex digits) of every parameter and buffer, to compare ranks."""
    h = hashlib.sha256()
    for k, v in sorted(_bare(model).state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


def _bare(model: nn.Module) -> nn.Module:
    return model.module if hasattr(model, "module") else model


@torch.no_grad()
def ema_update(teacher: nn.Module, student: nn.Module, alpha: float) -> None:
    """``θ_T ← α θ_T + (1 − α) θ_S`` for parameters and float buffers; integer buffers copied."""
    s_params = dict(_bare(student).named_parameters())
    for name, t in _bare(teacher).named_parameters():
        t.mul_(alpha).add_(s_params[name].detach(), alpha=1.0 - alpha)
    s_bufs = dict(_bare(student).named_buffers())
    for name, b in _bare(teacher).named_buffers():
        src = s_bufs[name]
        if b.is_floating_point():
            b.mul_(alpha).add_(src, alpha=1.0 - alpha)
        else:
            b.copy_(src)


class _Sampler:
    """Epoch-wise random permutation of ``n`` indices from a shared generator."""

    def __init__(self, n: int):
        self.n = n
        self.order = torch.zeros(0, dtype=torch.long)
        self.pos = 0
        self.epoch = 0

    def take(self, k: int, gen: torch.Generator) -> tuple[torch.Tensor, bool]:
        """Next ``k`` indices; the flag says an epoch ended within this draw."""
        out, wrapped = [], False
        while k > 0:
            if self.pos >= self.order.numel():
                if self.order.numel():
                    wrapped = True
                    self.epoch += 1
                self.order = torch.randperm(self.n, generator=gen)
                self.pos = 0
            chunk = self.order[self.pos : self.pos + k]
            out.append(chunk)
            self.pos += chunk.numel()
            k -= chunk.numel()
        return torch.cat(out), wrapped

    def state(self) -> dict:
        return {"order": self.order.clone(), "pos": self.pos, "epoch": self.epoch}

    def load(self, s: dict) -> None:
        self.order, self.pos, self.epoch = s["order"].clone(), int(s["pos"]), int(s["epoch"])


# --------------------------------------------------------------------------- trainer


class Trainer:
    """One training run of one method; call :meth:`run` (or :meth:`step` repeatedly).

    Parameters
    ----------
    config : TrainConfig
    data : TrainData
    out_dir : str or Path
        Where ``checkpoint.pt``, ``train_log.csv``, ``eval_log.csv``, ``final.safetensors``
        and ``summary.json`` go.
    init_state : dict, optional
        Starting state dict (the supervised model for semi-supervised methods).
    device : str
    progress : bool
        Show a tqdm bar on stderr (rank 0 only).
    listeners : list of callables, optional
        Called with a :class:`TrainProgress` after each step (for a GUI or a test).

    Raises
    ------
    SegmentationError
        If a semi-supervised method gets no unlabeled frames.
    """

    def __init__(
        self,
        config: TrainConfig,
        data: TrainData,
        out_dir: str | Path,
        init_state: dict | None = None,
        device: str = "cpu",
        progress: bool = True,
        listeners: list[Callable[[TrainProgress], None]] | None = None,
    ):
        if config.method.semi and data.unlabeled_frames.shape[0] == 0:
            raise SegmentationError(f"method {config.method.value} needs unlabeled frames; the dataset has none")
        self.config = config
        self.data = data
        self.out_dir = Path(out_dir)
        self.device = torch.device(device)
        self.listeners = list(listeners or [])
        self.rank, self.world = (_dist().get_rank(), _dist().get_world_size()) if _dist() else (0, 1)
        self.progress = progress and self.rank == 0
        wants_bf16 = config.bf16 and self.device.type == "cpu"
        self.autocast = wants_bf16 and native_bf16()
        if wants_bf16 and not self.autocast:
            log.info("this CPU has no native bfloat16 (AVX-512 BF16 / AMX): training in float32")
        self.memory_format = torch.channels_last if self.autocast else torch.contiguous_format
        self.ranges = aug.AUGMENTATIONS[config.augment]

        torch.manual_seed(config.seed)  # identical initialisation on every rank
        student = build_model()
        if init_state is not None:
            student.load_state_dict(init_state, strict=True)
        self.student = student.to(self.device, memory_format=self.memory_format)
        self.teacher: SemiResNeXtUnet | None = None
        if config.method is Method.MEAN_TEACHER:
            self.teacher = copy.deepcopy(self.student).eval()
            for p in self.teacher.parameters():
                p.requires_grad_(False)
        self.net: nn.Module = self.student
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel

            self.net = DistributedDataParallel(self.student)

        self.gen = torch.Generator().manual_seed(config.seed * 1000 + self.rank)
        # Training tensors, resized once (64×64, [0, 1]).
        self.xl = aug.resize_frames(data.labeled_frames)
        self.yl = aug.resize_masks(data.labeled_masks)
        self.xu = aug.resize_frames(data.unlabeled_frames) if data.unlabeled_frames.shape[0] else None
        self.lab_sampler = _Sampler(self.xl.shape[0])
        # Last detection loss of every labeled frame, for hard-example sampling.
        self.hardness = torch.full((self.xl.shape[0],), math.log(2.0))
        self.unl_sampler = _Sampler(0 if self.xu is None else self.xu.shape[0])

        self.iteration = 0
        self.phase = "focal" if config.method.semi else "bce"
        if config.method is Method.SUPERVISED and config.effective_switch_iter == 0:
            self.phase = "focal"
        lr = config.lr_bce if self.phase == "bce" else config.lr_focal
        self.optimizer = torch.optim.Adam(self.student.parameters(), lr=lr)
        self.best: dict[str, tuple[float, dict, dict]] = {}  # role -> (score, state, summary)
        self.last_val: dict[str, dict] = {}
        self.wall_s = 0.0

        # Method state.
        self.pseudo: torch.Tensor | None = None
        self.te_Z: torch.Tensor | None = None
        self.te_epoch_z: torch.Tensor | None = None
        self.te_t = 0
        if config.method is Method.PSEUDO_LABEL:
            self.pseudo = (self._predict64(self.student, self.xu) >= config.pseudo_threshold).float().unsqueeze(1)
        elif config.method is Method.TEMPORAL_ENSEMBLE:
            z0 = self._predict64(self.student, self.xu)
            self.te_Z = z0.clone() * (1.0 - config.te_alpha)  # so that Z / (1 - α^1) = z0
            self.te_epoch_z = z0.clone()
            self.te_t = 1

    # ---- small utilities

    def _predict64(self, model: nn.Module, x: torch.Tensor, batch: int = 64) -> torch.Tensor:
        was = model.training
        model.eval()
        out = []
        with torch.no_grad():
            for i in range(0, x.shape[0], batch):
                xb = x[i : i + batch].to(self.device, memory_format=self.memory_format)
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.autocast):
                    out.append(vein_probability(model(xb)).float().cpu())
        model.train(was)
        return torch.cat(out)

    def _forward(self, model: nn.Module, x: torch.Tensor) -> torch.Tensor:
        x = x.to(self.device, memory_format=self.memory_format)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.autocast):
            return model(x).float()

    def _sup_loss(self, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        y = y.to(self.device)
        if self.phase == "bce":
            return bce_loss(logits, y)
        return self._focal_sup(logits, y)

    def _focal_sup(self, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        # The supervised term on labeled frames after BCE: focal, plus the optional frame term.
        y = y.to(self.device)
        loss = focal_loss(logits, y)
        if self.config.detect_weight:
            loss = loss + self.config.detect_weight * detection_loss(logits, y)
        return loss

    def _take_labeled(self, k: int) -> torch.Tensor:
        # Uniform epoch-wise draw, with ``hard_fraction`` of the batch drawn by hardness.
        n_hard = min(round(self.config.hard_fraction * k), self.hardness.numel())
        il, _ = self.lab_sampler.take(k - n_hard, self.gen)
        if n_hard:
            hard = torch.multinomial(self.hardness + 1e-6, n_hard, replacement=False, generator=self.gen)
            il = torch.cat([il, hard])
        return il

    def _record_hardness(self, il: torch.Tensor, logits: torch.Tensor, y: torch.Tensor) -> None:
        if self.config.hard_fraction:
            with torch.no_grad():
                self.hardness[il] = detection_loss(logits.detach(), y.to(logits.device), reduction="none").cpu()

    def _set_lr(self, lr: float) -> None:
        for g in self.optimizer.param_groups:
            g["lr"] = lr

    @property
    def _mn(self) -> tuple[int, int]:
        # The paper's M and N: labeled and unlabeled images available.
        return self.xl.shape[0], (0 if self.xu is None else self.xu.shape[0])

    # ---- one step

    def step(self) -> dict:
        """One optimizer step of the configured method; returns the loss terms (floats)."""
        cfg, g = self.config, self.gen
        if cfg.method is Method.SUPERVISED and self.phase == "bce" and self.iteration >= cfg.effective_switch_iter:
            self._switch_to_focal()
        self.student.train()
        t0 = time.perf_counter()
        il = self._take_labeled(cfg.batch_size)
        sp_l = aug.sample_spatial(il.numel(), g)
        xl = aug.warp(self.xl[il], sp_l)
        yl = aug.warp(self.yl[il], sp_l)  # soft targets, warped like the images (bilinear)
        xl = aug.intensity(xl, aug.sample_intensity(il.numel(), g, self.ranges), g)
        terms: dict[str, float] = {}
        if cfg.method is Method.SUPERVISED:
            logits = self._forward(self.net, xl)
            loss = self._sup_loss(logits, yl)
            terms["sup"] = float(loss.detach())
        else:
            iu, wrapped = self.unl_sampler.take(cfg.unlabeled_batch_size, g)
            sp_u = aug.sample_spatial(iu.numel(), g)
            xu_sp = aug.warp(self.xu[iu], sp_u)
            m, n = self._mn
            if cfg.method is Method.MEAN_TEACHER:
                with torch.no_grad():
                    target = vein_probability(self._forward(self.teacher, xu_sp))
                xu_st = aug.intensity(xu_sp, aug.sample_intensity(iu.numel(), g, self.ranges), g)
                logits = self._forward(self.net, torch.cat([xl, xu_st]))
                sup = self._focal_sup(logits[: il.numel()], yl)
                semi = consistency_mse(logits[il.numel() :], target)
            elif cfg.method is Method.PSEUDO_LABEL:
                yu = (aug.warp(self.pseudo[iu], sp_u, mode="nearest") > 0.5).float()
                xu_st = aug.intensity(xu_sp, aug.sample_intensity(iu.numel(), g, self.ranges), g)
                logits = self._forward(self.net, torch.cat([xl, xu_st]))
                sup = self._focal_sup(logits[: il.numel()], yl)
                semi = focal_loss(logits[il.numel() :], yu.to(self.device))
            elif cfg.method is Method.PI_MODEL:
                xa = aug.intensity(xu_sp, aug.sample_intensity(iu.numel(), g, self.ranges), g)
                xb = aug.intensity(xu_sp, aug.sample_intensity(iu.numel(), g, self.ranges), g)
                logits = self._forward(self.net, torch.cat([xl, xa, xb]))
                k = il.numel()
                sup = self._focal_sup(logits[:k], yl)
                pa = torch.softmax(logits[k : k + iu.numel()], dim=1)[:, 1]
                pb = torch.softmax(logits[k + iu.numel() :], dim=1)[:, 1]
                semi = torch.mean((pa - pb) ** 2)
            else:  # TEMPORAL_ENSEMBLE
                if wrapped:
                    self._te_end_epoch()
                corr = 1.0 - cfg.te_alpha**self.te_t
                target_canon = (self.te_Z[iu] / corr).unsqueeze(1)
                target = aug.warp(target_canon, sp_u)[:, 0]
                xu_st = aug.intensity(xu_sp, aug.sample_intensity(iu.numel(), g, self.ranges), g)
                logits = self._forward(self.net, torch.cat([xl, xu_st]))
                sup = self._focal_sup(logits[: il.numel()], yl)
                semi = consistency_mse(logits[il.numel() :], target.to(self.device))
                with torch.no_grad():
                    z = torch.softmax(logits[il.numel() :].detach(), dim=1)[:, 1:2].cpu()
                    self.te_epoch_z[iu] = aug.warp(z, sp_u, inverse=True)[:, 0]
            loss = combined_loss(sup, semi, m, n, cfg.lambda1, cfg.semi_weight(self.iteration))
            terms["sup"], terms["semi"] = float(sup.detach()), float(semi.detach())
        self._record_hardness(il, logits[: il.numel()], yl)  # every method: labeled rows first
        if not torch.isfinite(loss):
            raise SegmentationError(
                f"{cfg.method.value}: loss became {float(loss)} at iteration {self.iteration}; "
                "lower the learning rate or check the data"
            )
        if self.phase == "focal" and cfg.anneal_iters:
            self._set_lr(cfg.focal_lr(self.iteration))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if self.world > 1:
            self._average_buffers()
        if self.teacher is not None:
            ema_update(self.teacher, self.student, cfg.ema_alpha)
        self.iteration += 1
        dt = time.perf_counter() - t0
        terms["loss"] = float(loss.detach())
        terms["step_time_s"] = dt
        self.wall_s += dt
        return terms

    @torch.no_grad()
    def _average_buffers(self) -> None:
        # DDP averages gradients, not BN running statistics: each rank's forward updates its
        # own. Average them after every step so that all ranks (and the teacher EMA) agree.
        dist = _dist()
        for b in self.student.buffers():
            if b.is_floating_point():
                dist.all_reduce(b, op=dist.ReduceOp.SUM)
                b.div_(self.world)

    def _te_end_epoch(self) -> None:
        a = self.config.te_alpha
        self.te_Z = a * self.te_Z + (1.0 - a) * self.te_epoch_z
        self.te_t += 1

    def _switch_to_focal(self) -> None:
        self.phase = "focal"
        self._set_lr(self.config.lr_focal)
        log.info("iteration %d: switching BCE -> focal loss, lr %.1e", self.iteration, self.config.lr_focal)

    # ---- validation

    def validate(self) -> dict[str, dict]:
        """Score student (and teacher) on the validation set; track the best state per role."""
        frames, masks, groups = self.data.validation()
        roles = {"model": self.student} if self.teacher is None else {"student": self.student, "teacher": self.teacher}
        out = {}
        for role, model in roles.items():
            prob = self._predict64(model, aug.resize_frames(frames))
            prob = aug.upsample_probabilities(prob, tuple(frames.shape[1:])).numpy()
            ev, _ = evaluate_model(model, frames, masks, groups, probabilities=prob)
            summary = _val_summary(ev)
            out[role] = summary
            score = _score(summary, self.config.select)
            if role not in self.best or score > self.best[role][0]:
                state = {k: v.detach().cpu().clone() for k, v in _bare(model).state_dict().items()}
                self.best[role] = (score, state, {**summary, "iteration": self.iteration})
        self.last_val = out
        return out

    # ---- checkpoints

    def checkpoint_state(self) -> dict:
        """Everything needed to continue exactly: models, optimizer, RNG, samplers, method state."""
        s = {
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "iteration": self.iteration,
            "phase": self.phase,
            "wall_s": self.wall_s,
            "student": _bare(self.student).state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "gen": self.gen.get_state(),
            "lab_sampler": self.lab_sampler.state(),
            "unl_sampler": self.unl_sampler.state(),
            "hardness": self.hardness.clone(),
            "best": {r: {"score": b[0], "state": b[1], "summary": json.dumps(b[2])} for r, b in self.best.items()},
            "last_val": json.dumps(self.last_val),
            "te_t": self.te_t,
        }
        if self.teacher is not None:
            s["teacher"] = self.teacher.state_dict()
        for name in ("pseudo", "te_Z", "te_epoch_z"):
            if getattr(self, name) is not None:
                s[name] = getattr(self, name)
        return s

    def save_checkpoint(self, path: str | Path | None = None) -> Path:
        path = Path(path) if path is not None else self.out_dir / "checkpoint.pt"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.checkpoint_state(), tmp)
        tmp.replace(path)  # atomic: a crash mid-write leaves the previous checkpoint
        return path

    def load_checkpoint(self, path: str | Path) -> None:
        """Resume from ``path`` (``torch.load(weights_only=True)``: no code is unpickled).

        Raises
        ------
        WeightsError
            If the file is unreadable, of another version, or of another configuration.
        """
        path = Path(path)
        try:
            s = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # truncated zip, pickle refused, missing file
            raise WeightsError(f"{path}: cannot read checkpoint ({type(exc).__name__}: {exc})") from None
        if not isinstance(s, dict) or s.get("version") != CHECKPOINT_VERSION:
            raise WeightsError(f"{path}: not a training checkpoint of version {CHECKPOINT_VERSION}")
        mine, theirs = self.config.to_dict(), dict(s["config"])
        for f in fields(TrainConfig):  # a checkpoint from before an option ran with its default
            if f.name not in theirs and f.default is not MISSING:
                theirs[f.name] = f.default
        # Budget, its annealed tail and eval/checkpoint cadence may change on resume (the lr is
        # a function of the iteration); everything else must match.
        for key in ("budget_iters", "anneal_iters", "eval_every", "checkpoint_every"):
            mine.pop(key), theirs.pop(key, None)
        if s.get("phase") == "bce" and int(s["iteration"]) < self.config.effective_switch_iter:
            # The BCE -> focal switch has not happened yet: its schedule may still change.
            for key in ("switch_iter", "switch_dsc"):
                mine.pop(key), theirs.pop(key, None)
        if mine != theirs:
            diff = {k: (theirs.get(k), mine.get(k)) for k in mine if theirs.get(k) != mine.get(k)}
            raise WeightsError(f"{path}: checkpoint was written with other settings {diff}; resume with the same ones")
        _bare(self.student).load_state_dict(s["student"])
        if self.teacher is not None:
            self.teacher.load_state_dict(s["teacher"])
        self.optimizer.load_state_dict(s["optimizer"])
        self.gen.set_state(s["gen"])
        self.lab_sampler.load(s["lab_sampler"])
        self.unl_sampler.load(s["unl_sampler"])
        if "hardness" in s:  # checkpoints from before hard-example sampling lack it
            self.hardness = s["hardness"].clone()
        self.iteration, self.phase, self.wall_s = int(s["iteration"]), s["phase"], float(s["wall_s"])
        self.best = {r: (float(b["score"]), b["state"], json.loads(b["summary"])) for r, b in s["best"].items()}
        self.last_val = json.loads(s["last_val"])
        self.te_t = int(s["te_t"])
        for name in ("pseudo", "te_Z", "te_epoch_z"):
            if name in s:
                setattr(self, name, s[name])

    # ---- the loop

    def run(self, resume: bool = False, save_final: bool = True) -> TrainResult:
        """Train up to ``budget_iters``, validating, logging and checkpointing on the way.

        With ``resume`` and an existing ``out_dir/checkpoint.pt`` training continues from it.
        """
        from tqdm import tqdm

        cfg = self.config
        ckpt = self.out_dir / "checkpoint.pt"
        if resume and ckpt.is_file():
            self.load_checkpoint(ckpt)
            log.info("resumed %s at iteration %d from %s", cfg.method.value, self.iteration, ckpt)
            if self.rank == 0:
                for name in ("train_log.csv", "eval_log.csv"):
                    _truncate_log(self.out_dir / name, self.iteration)
        is_main = self.rank == 0
        if is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        train_log = eval_log = None
        if is_main:
            train_log = _CsvLog(self.out_dir / "train_log.csv", ["iteration", "method", "phase", "loss", "sup", "semi",
                                                                 "lr", "step_time_s"])  # fmt: skip
            eval_log = _CsvLog(self.out_dir / "eval_log.csv", ["iteration", "role", "dice", "failure_rate",
                               "centroid_error_px", "centroid_error_detected_px", "false_positive_rate"])  # fmt: skip
        bar = tqdm(
            total=cfg.budget_iters,
            initial=self.iteration,
            desc=cfg.method.value,
            file=sys.stderr,
            disable=not self.progress,
            mininterval=2.0,
            dynamic_ncols=True,
        )
        try:
            while self.iteration < cfg.budget_iters:
                terms = self.step()
                bar.update(1)
                bar.set_postfix(loss=f"{terms['loss']:.4f}", s_it=f"{terms['step_time_s']:.2f}", refresh=False)
                if train_log is not None:
                    train_log.write(
                        [self.iteration, cfg.method.value, self.phase, terms["loss"], terms.get("sup", ""),
                         terms.get("semi", ""), self.optimizer.param_groups[0]["lr"], terms["step_time_s"]]
                    )  # fmt: skip
                at_end = self.iteration >= cfg.budget_iters
                if (cfg.eval_every and self.iteration % cfg.eval_every == 0) or at_end:
                    self._validate_and_log(eval_log)
                if (self.iteration % cfg.checkpoint_every == 0 or at_end) and is_main:
                    self.save_checkpoint(ckpt)
                for listener in self.listeners:
                    listener(
                        TrainProgress(cfg.method.value, self.iteration, cfg.budget_iters, terms["loss"], self.phase,
                                      terms["step_time_s"], dict(self.last_val))
                    )  # fmt: skip
            if not self.best and is_main:
                self._validate_and_log(eval_log)
        finally:
            bar.close()
            for f in (train_log, eval_log):
                if f is not None:
                    f.close()
        checksums = self._check_ranks()
        return self._finish(save_final and is_main, checksums)

    def _validate_and_log(self, eval_log) -> None:
        dist = _dist()
        val = self.validate() if self.rank == 0 else {}
        if eval_log is not None:
            for role, s in val.items():
                eval_log.write([self.iteration, role, *(s[k] for k in eval_log.fields[2:])])
        # A DSC-triggered BCE -> focal switch must happen on every rank at the same step.
        cfg = self.config
        want = float(
            cfg.method is Method.SUPERVISED
            and self.phase == "bce"
            and cfg.switch_dsc is not None
            and self.rank == 0
            and _score(val.get("model", {})) >= cfg.switch_dsc
        )
        if dist is not None:
            t = torch.tensor([want])
            dist.broadcast(t, src=0)
            want = float(t.item())
        if want:
            self._switch_to_focal()

    def _check_ranks(self) -> list[str]:
        mine = param_checksum(self.student)
        dist = _dist()
        if dist is None:
            return [mine]
        allc: list = [None] * self.world
        dist.all_gather_object(allc, mine)
        if len(set(allc)) != 1:
            raise SegmentationError(f"DDP ranks ended with different weights {allc}; the run is not usable")
        return allc

    def _finish(self, write: bool, checksums: list[str]) -> TrainResult:
        cfg = self.config
        if not self.best:  # non-zero ranks never validate: use the final weights
            states = {"model": {k: v.detach().cpu().clone() for k, v in _bare(self.student).state_dict().items()}}
            return TrainResult(
                cfg.method, states, "model", {}, self.iteration, self.wall_s, None, checksums, self.autocast
            )
        models = {role: b[1] for role, b in self.best.items()}
        primary = max(self.best, key=lambda r: self.best[r][0])
        val = {role: b[2] for role, b in self.best.items()}
        path = None
        if write:
            info = {"method": cfg.method.value, "config": cfg.to_dict(), "val": val, "iterations": self.iteration,
                    "train_wall_s": round(self.wall_s, 1), "world_size": self.world}  # fmt: skip
            # The primary role first, so that a reader that takes the first one gets it too.
            ordered = {primary: models[primary], **{r: m for r, m in models.items() if r != primary}}
            path = str(save_weights(self.out_dir / "final.safetensors", ordered, primary=primary, info=info))
            summary = {**info, "primary": primary, "param_checksums": checksums, "weights": path}
            (self.out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        return TrainResult(
            cfg.method, models, primary, val, self.iteration, self.wall_s, path, checksums, self.autocast
        )


def _truncate_log(path: Path, iteration: int) -> None:
    """Drop log rows past ``iteration`` (steps after the checkpoint are re-run on resume)."""
    if not path.is_file():
        return
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    kept = [rows[0]] + [r for r in rows[1:] if r and r[0].isdigit() and int(r[0]) <= iteration]
    if len(kept) != len(rows):
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            csv.writer(f).writerows(kept)
        tmp.replace(path)


class _CsvLog:
    """Append-only CSV log, flushed per row so a crash loses nothing written."""

    def __init__(self, path: Path, fields: list[str]):
        self.fields = fields
        new = not path.exists() or path.stat().st_size == 0
        self._f = path.open("a", newline="")
        self._w = csv.writer(self._f)
        if new:
            self._w.writerow(fields)
            self._f.flush()

    def write(self, row: list) -> None:
        self._w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])
        self._f.flush()

    def close(self) -> None:
        self._f.close()


# --------------------------------------------------------------------------- pipelines


#: Settings of the semi-supervised loss only: a supervised run never takes them, so its
#: checkpoint resumes whatever they are set to.
SEMI_ONLY_SETTINGS = ("rampup_iters", "lambda2")


def supervised_overrides(overrides: dict) -> dict:
    """``overrides`` without :data:`SEMI_ONLY_SETTINGS`, for a supervised :class:`TrainConfig`."""
    return {k: v for k, v in overrides.items() if k not in SEMI_ONLY_SETTINGS}


def train_method(
    method: Method,
    data: TrainData,
    out_dir: str | Path,
    *,
    budget_iters: int,
    sup_budget_iters: int | None = None,
    init_state: dict | None = None,
    resume: bool = False,
    device: str = "cpu",
    progress: bool = True,
    config_overrides: dict | None = None,
) -> tuple[TrainResult, TrainResult | None]:
    """Train ``method``; a semi-supervised method without ``init_state`` first trains the
    supervised model for ``sup_budget_iters`` under ``out_dir/supervised``.

    Returns
    -------
    (result, supervised_result) — the latter ``None`` when no supervised phase ran here.
    """
    overrides = dict(config_overrides or {})
    out_dir = Path(out_dir)
    sup_result = None
    sup_overrides = supervised_overrides(overrides)
    if method.semi and init_state is None:
        if not sup_budget_iters:
            raise SegmentationError(
                f"{method.value} starts from a supervised model: pass --init WEIGHTS or a supervised budget"
            )
        sup_result = Trainer(
            TrainConfig(Method.SUPERVISED, sup_budget_iters, **sup_overrides), data, out_dir / "supervised",
            device=device, progress=progress,
        ).run(resume=resume)  # fmt: skip
        init_state = sup_result.models[sup_result.primary]
    if method is Method.SUPERVISED:
        result = Trainer(
            TrainConfig(method, budget_iters, **sup_overrides), data, out_dir, init_state, device, progress
        )
        return result.run(resume=resume), None
    semi_overrides = {k: v for k, v in overrides.items() if k not in ("switch_iter", "switch_dsc")}
    cfg = TrainConfig(method, budget_iters, **semi_overrides)
    result = Trainer(cfg, data, out_dir / method.value if sup_result else out_dir, init_state, device, progress).run(
        resume=resume
    )
    return result, sup_result


def config_dict(result: TrainResult) -> dict:
    """JSON-friendly view of a :class:`TrainResult` (without the tensors)."""
    # TrainResult holds tensors, so no dataclasses.asdict.
    return {
        "method": result.method.value, "primary": result.primary, "val": result.val, "iterations": result.iterations,
        "wall_s": result.wall_s, "weights_path": result.weights_path, "param_checksums": result.param_checksums,
    }  # fmt: skip


def segment_frames(seg, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masks (N, H, W), centroids (N, 2; NaN where no vein) and accept flags (N,) of a Segmenter."""
    n = len(frames)
    pred = np.zeros((n, *frames.shape[1:3]), np.uint8)
    cent = np.full((n, 2), np.nan)
    acc = np.zeros(n, bool)
    for i in range(n):
        r = seg.segment(frames[i])
        pred[i], acc[i] = r.mask, r.accepted
        if r.centroid_px is not None:
            cent[i] = r.centroid_px
    return pred, cent, acc


def evaluate_weights(
    weights: str | Path,
    dataset: str | Path,
    *,
    role: str | None = None,
    backend: str = "torch-fp32",
    postprocess_config=None,
) -> dict:
    """Score a weights file on a dataset through the inference engine, as ``venibot segment`` runs it.

    Every frame goes through :class:`app.segmentation.inference.Segmenter` (pre-processing,
    network on ``backend``, post-processing at 64×64, mask mapped to the frame size).

    Returns
    -------
    dict
        DSC (mean, std over vein frames), failure rate, centroid error (paper convention
        and detected-only), false-positive rate on vein-free frames, acceptance rates of
        the reject rule, and the counts.
    """
    from app.imaging.dataset import load_dataset
    from app.segmentation.inference import Segmenter
    from app.segmentation.metrics import evaluate

    ds = load_dataset(dataset)
    seg = Segmenter(weights, backend=backend, role=role, config=postprocess_config)
    cfg = seg.config  # the file's validated values unless one was given
    pred, cent, acc = segment_frames(seg, ds.frames)
    true_c = np.asarray(ds.centroid_px, np.float64)
    o = evaluate(pred, ds.masks, ds.volunteer, pred_centroids_px=cent, true_centroids_px=true_c, accepted=acc).overall
    return {
        "weights": str(weights), "dataset": str(dataset), "role": seg.role, "backend": seg.backend.value,
        "postprocess": {"open_kernel_px": cfg.open_kernel_px, "close_kernel_px": cfg.close_kernel_px,
                        "presence_threshold": cfg.presence_threshold},
        "field_of_view": seg.field_of_view,
        "dice": o.dice.mean, "dice_std": o.dice.std, "failure_rate": o.failure_rate,
        "centroid_error_px": o.centroid_error_px.mean, "centroid_error_detected_px": o.centroid_error_detected_px.mean,
        "false_positive_rate": o.false_positive_rate, "acceptance_rate": o.acceptance_rate,
        "false_accept_rate": o.false_accept_rate, "centroid_error_accepted_px": o.centroid_error_accepted_px.mean,
        "wrong_target_accept_rate": o.wrong_target_accept_rate,
        "n_vein_frames": o.n_vein_frames, "n_vein_free_frames": o.n_vein_free_frames,
    }  # fmt: skip

"""Save and load :class:`~app.segmentation.model.SemiResNeXtUnet` weights as safetensors.

Never pickle: a weights file is a plain safetensors file (tensors + a string header).
One file may hold several *roles* of the same architecture, e.g. ``teacher`` and
``student`` of a mean-teacher run; tensor keys are ``"<role>/<state-dict key>"`` and the
header names the *primary* role (the one a plain :func:`load_model` returns).

The header (safetensors ``__metadata__``, strings only) holds:

``format``                ``"venibot-weights"``
``format_version``        :data:`FORMAT_VERSION`
``architecture``          :data:`~app.segmentation.model.ARCHITECTURE`
``architecture_version``  :data:`~app.segmentation.model.ARCHITECTURE_VERSION`
``layout_sha256``         hash of the model's state-dict key/shape layout
``content_sha256``        hash of every tensor's key, dtype, shape and bytes
``dtype``                 ``"float32"`` or ``"float16"`` (storage of floating tensors)
``roles``, ``primary``    comma-separated roles, and the default one
``info``                  JSON object with free-form provenance (command, data, metrics)

A file of another architecture, another layout, with changed tensor bytes or header, or
cut short is refused with :class:`~app.errors.WeightsError`.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from app.errors import WeightsError
from app.paths import resource
from app.segmentation.architecture import ARCHITECTURE, ARCHITECTURE_VERSION

if TYPE_CHECKING:  # torch is imported where tensors are handled: reading a header needs none
    import torch
    from torch import nn

    from app.segmentation.model import SemiResNeXtUnet

#: Version of this file layout (header keys, role prefixes).
FORMAT_VERSION = "1"
#: Shipped default weights (mean teacher on simulated frames and generic phantoms), loaded by
#: the GUI and the CLI; they hold up on frames of other simulators.
DEFAULT_WEIGHTS = resource("models", "venibot_semi_resnext_unet.safetensors")
#: Shipped opt-in weights trained on the project's simulator alone: a little better on its
#: frames, poor on anyone else's (see the model card).
SIMULATOR_WEIGHTS = resource("models", "venibot_semi_resnext_unet_simulator.safetensors")
#: Names that ``--weights`` and :class:`~app.segmentation.inference.Segmenter` accept for the shipped files.
SHIPPED_WEIGHTS = {"default": DEFAULT_WEIGHTS, "simulator": SIMULATOR_WEIGHTS}
#: Role used when a single model is saved.
DEFAULT_ROLE = "model"

_ROLE_SEP = "/"


def resolve_weights(weights: str | Path | None) -> Path:
    """The weights file for ``weights``: ``None`` or ``"default"`` gives the shipped default,
    ``"simulator"`` the simulator-only file; anything else is a path (an existing file of
    that name wins over the shipped names)."""
    if weights is None:
        return DEFAULT_WEIGHTS
    if str(weights) in SHIPPED_WEIGHTS and not Path(weights).exists():
        return SHIPPED_WEIGHTS[str(weights)]
    return Path(weights)


@dataclass(frozen=True, slots=True)
class WeightsInfo:
    """What a weights file says about itself.

    Attributes
    ----------
    path : str
        The file read.
    architecture, architecture_version : str
        As written by :func:`save_weights`; always the current ones after a successful load.
    dtype : str
        Storage dtype of the floating tensors (``"float32"`` or ``"float16"``).
    roles : tuple[str, ...]
        Models in the file, e.g. ``("teacher", "student")``.
    primary : str
        The role :func:`load_model` returns by default.
    info : dict
        Free-form provenance (training command, data, metrics).
    """

    path: str
    architecture: str
    architecture_version: str
    dtype: str
    roles: tuple[str, ...]
    primary: str
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.primary not in self.roles:
            raise ValueError(f"primary role {self.primary!r} is not one of the roles {self.roles}")


def layout_sha256(state_dict: Mapping[str, torch.Tensor]) -> str:
    """Hash of a state dict's sorted keys and shapes (dtype-independent), hex."""
    h = hashlib.sha256()
    for key in sorted(state_dict):
        h.update(f"{key}:{tuple(state_dict[key].shape)};".encode())
    return h.hexdigest()


def _content_sha256(tensors: Mapping[str, torch.Tensor]) -> str:
    import torch

    h = hashlib.sha256()
    for key in sorted(tensors):
        t = tensors[key].detach().cpu().contiguous()
        h.update(f"{key}:{t.dtype}:{tuple(t.shape)};".encode())
        # Hash the raw bytes through a uint8 view: works for every dtype, fp16 included.
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


@functools.cache
def _expected_layout() -> str:
    from app.segmentation.model import SemiResNeXtUnet

    return layout_sha256(SemiResNeXtUnet().state_dict())


def _as_state_dict(model: nn.Module | Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    from torch import nn

    sd = model.state_dict() if isinstance(model, nn.Module) else dict(model)
    # DDP / torch.compile wrap the keys; strip the wrappers so files are interchangeable.
    out = {}
    for k, v in sd.items():
        for prefix in ("module.", "_orig_mod."):
            if k.startswith(prefix):
                k = k[len(prefix) :]
        out[k] = v
    return out


def save_weights(
    path: str | Path,
    models: nn.Module | Mapping[str, torch.Tensor] | Mapping[str, nn.Module | Mapping[str, torch.Tensor]],
    *,
    primary: str | None = None,
    fp16: bool = False,
    info: Mapping[str, object] | None = None,
) -> Path:
    """Write one or several models of the current architecture to a safetensors file.

    Parameters
    ----------
    path : str or Path
        Output file; written to a temporary name first, then renamed (no half files).
    models : Module, state dict, or mapping role -> Module / state dict
        A single model is stored under the role ``"model"``.
    primary : str, optional
        Default role; the first role when omitted.
    fp16 : bool
        Store floating tensors as float16 (halves the file); loading restores float32.
    info : mapping, optional
        JSON-serialisable provenance written into the header.

    Raises
    ------
    WeightsError
        If a model's layout is not that of :class:`SemiResNeXtUnet`, a role name is bad,
        or ``info`` is not JSON-serialisable.
    """
    import torch
    from safetensors.torch import save_file
    from torch import nn

    if isinstance(models, nn.Module) or (
        isinstance(models, Mapping) and models and all(isinstance(v, torch.Tensor) for v in models.values())
    ):
        roles_map = {DEFAULT_ROLE: models}
    else:
        roles_map = dict(models)
    if not roles_map:
        raise WeightsError("save_weights: no model given")
    expected = _expected_layout()
    tensors: dict[str, torch.Tensor] = {}
    for role, model in roles_map.items():
        if not role or _ROLE_SEP in role or "," in role:
            raise WeightsError(f"role name {role!r} must be non-empty without '/' or ','")
        sd = _as_state_dict(model)
        got = layout_sha256(sd)
        if got != expected:
            raise WeightsError(
                f"role {role!r}: state dict layout {got[:12]} is not that of {ARCHITECTURE} "
                f"v{ARCHITECTURE_VERSION} ({expected[:12]}); save a SemiResNeXtUnet"
            )
        for k, v in sd.items():
            t = v.detach().to("cpu")
            if fp16 and t.is_floating_point():
                t = t.to(torch.float16)
            elif t.is_floating_point():
                t = t.to(torch.float32)
            tensors[f"{role}{_ROLE_SEP}{k}"] = t.contiguous()
    primary = primary or next(iter(roles_map))
    if primary not in roles_map:
        raise WeightsError(f"primary role {primary!r} is not one of {sorted(roles_map)}")
    try:
        info_json = json.dumps(dict(info or {}), sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise WeightsError(f"weights info is not JSON-serialisable: {exc}") from None
    metadata = {
        "format": "venibot-weights",
        "format_version": FORMAT_VERSION,
        "architecture": ARCHITECTURE,
        "architecture_version": str(ARCHITECTURE_VERSION),
        "layout_sha256": expected,
        "dtype": "float16" if fp16 else "float32",
        "roles": ",".join(roles_map),
        "primary": primary,
        "info": info_json,
    }
    metadata["content_sha256"] = _content_sha256(tensors)
    metadata["header_sha256"] = _header_sha256(metadata)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=metadata)
    tmp.chmod(0o644)  # a shipped file must be readable by every user, whatever the umask of the temp file
    tmp.replace(path)
    return path


def _header_sha256(metadata: Mapping[str, str]) -> str:
    h = hashlib.sha256()
    for k in sorted(metadata):
        if k != "header_sha256":
            h.update(f"{k}={metadata[k]}\n".encode())
    return h.hexdigest()


def read_weights(path: str | Path) -> tuple[dict[str, dict[str, torch.Tensor]], WeightsInfo]:
    """Read and verify a weights file.

    Returns
    -------
    state_dicts : dict role -> state dict
        Float tensors are float32 whatever the storage dtype.
    info : WeightsInfo

    Raises
    ------
    WeightsError
        If the file is missing, not safetensors, truncated, of another architecture or
        layout, or its tensors or header do not match their recorded hashes.
    """
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"weights file {path} not found; train one with `venibot train` or pass --weights")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = dict(f.metadata() or {})
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open has no iterator
    except Exception as exc:  # safetensors raises its own SafetensorError, OSError, ValueError...
        with path.open("rb") as fh:
            magic = fh.read(4)
        if magic == b"PK\x03\x04" or (magic[:1] == b"\x80" and magic[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05")):
            # a torch.save zip archive, or a bare pickle (protocols 2-5)
            raise WeightsError(
                f"{path}: a PyTorch pickle (a training checkpoint?), which is never loaded here: a pickle "
                "can run code. Use the final.safetensors that `venibot train` writes beside its "
                "checkpoint, or its --export file"
            ) from None
        raise WeightsError(
            f"{path}: not a readable safetensors file ({type(exc).__name__}: {exc}); "
            "the file is truncated or corrupt: re-download or re-train it"
        ) from None
    if meta.get("format") != "venibot-weights":
        raise WeightsError(f"{path}: not a VeniBot weights file (header format={meta.get('format')!r})")
    arch, version = meta.get("architecture"), meta.get("architecture_version")
    if arch != ARCHITECTURE or version != str(ARCHITECTURE_VERSION):
        raise WeightsError(
            f"{path}: architecture {arch!r} v{version} does not match this program's "
            f"{ARCHITECTURE!r} v{ARCHITECTURE_VERSION}; use weights trained for this version"
        )
    if meta.get("header_sha256") != _header_sha256(meta):
        raise WeightsError(f"{path}: header does not match its recorded hash (tampered); refusing it")
    if meta.get("content_sha256") != _content_sha256(tensors):
        raise WeightsError(f"{path}: tensor data does not match its recorded hash (tampered or corrupt); refusing it")
    expected = _expected_layout()
    if meta.get("layout_sha256") != expected:
        raise WeightsError(f"{path}: recorded layout differs from {ARCHITECTURE} v{ARCHITECTURE_VERSION}")
    roles = tuple(r for r in meta.get("roles", "").split(",") if r)
    state_dicts: dict[str, dict[str, torch.Tensor]] = {r: {} for r in roles}
    for key, t in tensors.items():
        role, sep, sub = key.partition(_ROLE_SEP)
        if not sep or role not in state_dicts:
            raise WeightsError(f"{path}: tensor {key!r} belongs to no role of {roles}")
        state_dicts[role][sub] = t.float() if t.is_floating_point() else t
    for role, sd in state_dicts.items():
        got = layout_sha256(sd)
        if got != expected:
            raise WeightsError(
                f"{path}: role {role!r} has layout {got[:12]}, expected {expected[:12]} "
                f"({ARCHITECTURE} v{ARCHITECTURE_VERSION}); the file is of another architecture"
            )
    try:
        info_dict = json.loads(meta.get("info", "{}"))
        info = WeightsInfo(
            path=str(path),
            architecture=arch,
            architecture_version=version,
            dtype=meta.get("dtype", ""),
            roles=roles,
            primary=meta.get("primary", ""),
            info=info_dict if isinstance(info_dict, dict) else {},
        )
    except (ValueError, TypeError) as exc:
        raise WeightsError(f"{path}: malformed header: {exc}") from None
    return state_dicts, info


def load_model(
    path: str | Path | None = None, role: str | None = None, device: str | torch.device = "cpu"
) -> SemiResNeXtUnet:
    """Build a :class:`SemiResNeXtUnet` from a weights file, in eval mode, float32.

    Parameters
    ----------
    path : str or Path, optional
        Weights file; :data:`DEFAULT_WEIGHTS` when omitted.
    role : str, optional
        Which model of the file (``"teacher"``, ``"student"``...); the primary one by default.
    device : str or torch.device

    Raises
    ------
    WeightsError
        As :func:`read_weights`, or if ``role`` is not in the file.
    """
    from app.segmentation.model import SemiResNeXtUnet

    state_dicts, info = read_weights(DEFAULT_WEIGHTS if path is None else path)
    role = role or info.primary
    if role not in state_dicts:
        raise WeightsError(f"{info.path}: no role {role!r}; the file holds {list(info.roles)}")
    model = SemiResNeXtUnet()
    model.load_state_dict(state_dicts[role], strict=True)
    return model.to(device).eval()


def load_models(path: str | Path | None = None, device: str | torch.device = "cpu") -> dict[str, SemiResNeXtUnet]:
    """Every model of a weights file by role (e.g. teacher and student), in eval mode."""
    from app.segmentation.model import SemiResNeXtUnet

    state_dicts, _ = read_weights(DEFAULT_WEIGHTS if path is None else path)
    out = {}
    for role, sd in state_dicts.items():
        m = SemiResNeXtUnet()
        m.load_state_dict(sd, strict=True)
        out[role] = m.to(device).eval()
    return out

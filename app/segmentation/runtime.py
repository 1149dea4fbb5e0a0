"""Fast CPU back-ends for the segmentation network, with a fallback chain.

The network (~1.5 GMAC per 64 x 64 frame) runs in plain eager fp32 PyTorch in ~20 ms on
two cores, three times over the live budget. The back-ends here run the **same network
with the same weights**, re-expressed for inference by exact algebra, then quantised:

1. :func:`inference_graph` rewrites the trained :class:`~app.segmentation.model.SemiResNeXtUnet`
   without changing its function (max |Δlogit| ~1e-6 in fp32):

   * every batch norm is folded into the convolution (or transposed convolution) before it;
   * for ONNX Runtime, each 3 x 3 stride-2 transposed convolution (``padding=1,
     output_padding=1``) becomes four small convolutions, one per output phase (1 x 1,
     1 x 2, 2 x 1, 2 x 2 taps), and a pixel shuffle: ONNX Runtime has no fast int8
     transposed convolution. OpenVINO has one, and there the transposed convolutions stay;
   * the 32-group ResNeXt 3 x 3 convolutions (4-8 channels per group) are merged into 4
     groups with block-diagonal weights: more MACs, but a few large GEMMs beat 32 tiny ones;
   * each convolution on a skip concatenation ``conv(cat([u, s]))`` becomes
     ``conv_u(u) + conv_s(s)``;
   * the two-class softmax head becomes ``sigmoid(l_vein - l_background)``, one output
     channel (identical maths), so the runtime returns the vein probability directly.

2. The graph is exported to ONNX and quantised statically with ONNX Runtime's tools (QDQ,
   per-channel symmetric int8 weights, uint8 activations calibrated on ultrasound frames).
   The first convolution (raw image), the one-channel head and the sigmoid stay in float.
   The quantised model is cached on disk, keyed by the weights' content, the calibration
   frames, the graph variant and the ONNX Runtime version. It runs on

   * :data:`Backend.OPENVINO_INT8`: OpenVINO's CPU plugin (oneDNN brgemm int8 kernels on
     AVX-512 VNNI, float layers in bf16 where the CPU has AVX-512 BF16), or
   * :data:`Backend.ONNX_INT8`: ONNX Runtime's VNNI int8 kernels.

Choice (measured by ``venibot bench --suite segmentation``; network alone, idle two-core
AVX-512 machine, p50): OpenVINO int8 4.7 ms on two threads (8.8 ms on one), ONNX Runtime
int8 7.5 ms on two threads (10.8 on one), eager fp32 ~22 ms. ``backend="auto"`` walks
:data:`FALLBACK_CHAIN` and takes the first one that builds and agrees with the eager fp32
reference on a probe batch.

Running the built ONNX bytes, and reopening a validated engine at the next start without
torch, is :mod:`app.segmentation.engines`' part (its names are re-exported here).
"""

from __future__ import annotations

import copy
import hashlib
import logging
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from app.errors import SegmentationError
from app.paths import ROOT
from app.segmentation.cpu import native_bf16
from app.segmentation.engines import (  # noqa: F401 - the engines' names, re-exported
    BUILD_TIMEOUT_S,
    FALLBACK_CHAIN,
    INT8_BACKENDS,
    MAX_PROBE_DIFF,
    PROBE_FRAMES,
    RECIPE_VERSION,
    AdaptiveThreads,
    Backend,
    EngineRecord,
    FrameRunner,
    Runner,
    default_cache_dir,
    needs_calibration,
    onnx_engine,
    openvino_config,
    openvino_engine,
    probe_difference,
    prune_cache,
    touch,
)
from app.segmentation.model import INPUT_SIZE_PX, SemiResNeXtUnet

log = logging.getLogger(__name__)

#: Whether a cache miss exports and quantises in a child process (False inside a child).
BUILD_IN_CHILD = True


# --------------------------------------------------------------------------------------
# Exact graph rewrite
# --------------------------------------------------------------------------------------


def _bn_scale_shift(bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    scale = bn.weight.detach() / torch.sqrt(bn.running_var.detach() + bn.eps)
    shift = bn.bias.detach() - bn.running_mean.detach() * scale
    return scale, shift


def _fold_bn(layer: nn.Conv2d | nn.ConvTranspose2d, bn: nn.BatchNorm2d, out_dim: int) -> nn.Module:
    """A copy of ``layer`` with ``bn`` folded in; ``out_dim`` is the weight's output-channel axis."""
    scale, shift = _bn_scale_shift(bn)
    out = copy.deepcopy(layer)
    shape = [1] * layer.weight.ndim
    shape[out_dim] = -1
    bias = layer.bias.detach() if layer.bias is not None else torch.zeros_like(scale)
    out.weight = nn.Parameter(layer.weight.detach() * scale.reshape(shape))
    out.bias = nn.Parameter(bias * scale + shift)
    return out


def _fold_conv_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    return _densify(_fold_bn(conv, bn, 0))


#: Groups the 32-group ResNeXt convolutions are merged into (block-diagonal weights).
#: Measured (ORT int8, one core): 32 groups 11.1 ms, 8: 10.3, 4: 10.1, dense: 10.9.
MERGED_GROUPS = 4


def _densify(conv: nn.Conv2d, groups: int = MERGED_GROUPS) -> nn.Conv2d:
    """Grouped convolution -> one with fewer, larger groups and block-diagonal weights (exact).

    ``g`` groups become ``groups``: original group ``k`` lands in new group ``k // (g / groups)``
    at block ``k % (g / groups)`` of it; the other blocks are zero.
    """
    g, cin, cout = conv.groups, conv.in_channels, conv.out_channels
    if g <= groups or g % groups:
        return conv
    ig, og = cin // g, cout // g
    per = g // groups  # original groups per merged group
    weight = torch.zeros(cout, cin // groups, *conv.kernel_size)
    for k in range(g):
        blk = k % per
        weight[k * og : (k + 1) * og, blk * ig : (blk + 1) * ig] = conv.weight.detach()[k * og : (k + 1) * og]
    out = nn.Conv2d(cin, cout, conv.kernel_size, stride=conv.stride, padding=conv.padding, groups=groups, bias=True)
    out.weight.data = weight
    out.bias.data = conv.bias.detach().clone() if conv.bias is not None else torch.zeros(cout)
    return out


class ConvReLU(nn.Module):
    """Convolution (BN folded) + ReLU."""

    def __init__(self, conv: nn.Conv2d, relu: bool = True):
        super().__init__()
        self.conv = conv
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(x)
        return F.relu(y) if self.relu else y


class SubPixelDeconv(nn.Module):
    """``ConvTranspose2d(k=3, s=2, p=1, output_padding=1)`` + BN + ReLU as 4 phase convolutions + pixel shuffle.

    Output pixel ``(2i + a, 2j + b)`` of the transposed convolution only sees inputs
    ``(i + dy, j + dx)`` with ``dy, dx in {0, 1}`` through kernel tap
    ``k(a, d)``: ``k(0, 0) = 1``, ``k(1, 0) = 2``, ``k(1, 1) = 0`` (``k(0, 1)`` unused).
    """

    _TAP = {(0, 0): 1, (1, 0): 2, (1, 1): 0}

    def __init__(self, deconv: nn.ConvTranspose2d, bn: nn.BatchNorm2d):
        super().__init__()
        if (
            deconv.kernel_size != (3, 3)
            or deconv.stride != (2, 2)
            or deconv.padding != (1, 1)
            or deconv.output_padding != (1, 1)
            or deconv.groups != 1
        ):
            raise SegmentationError(
                "SubPixelDeconv supports only 3x3 stride-2 transposed convolutions with padding 1 "
                f"and output_padding 1, got kernel {deconv.kernel_size}, stride {deconv.stride}"
            )
        w = deconv.weight.detach()  # (C_in, C_out, 3, 3)
        cin, cout = w.shape[:2]
        kernel = torch.zeros(cout, 2, 2, cin, 2, 2)
        for (a, dy), ky in self._TAP.items():
            for (b, dx), kx in self._TAP.items():
                kernel[:, a, b, :, dy, dx] = w[:, :, ky, kx].t()
        scale, shift = _bn_scale_shift(bn)
        bias = deconv.bias.detach() if deconv.bias is not None else torch.zeros(cout)
        kernel = kernel * scale[:, None, None, None, None, None]
        folded_bias = bias * scale + shift
        # One convolution per output phase with only the taps it uses: (0, 0) 1 x 1,
        # (0, 1) 1 x 2, (1, 0) 2 x 1, (1, 1) 2 x 2 - 9 taps in all instead of 16.
        self.phases = nn.ModuleList()
        for a, b in ((0, 0), (0, 1), (1, 0), (1, 1)):
            conv = nn.Conv2d(cin, cout, (a + 1, b + 1), bias=True)
            conv.weight.data = kernel[:, a, b, :, : a + 1, : b + 1].contiguous()
            conv.bias.data = folded_bias.clone()
            self.phases.append(conv)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p00, p01, p10, p11 = self.phases
        ys = [
            F.relu(p00(x)),
            F.relu(p01(F.pad(x, (0, 1, 0, 0)))),
            F.relu(p10(F.pad(x, (0, 0, 0, 1)))),
            F.relu(p11(F.pad(x, (0, 1, 0, 1)))),
        ]
        n, c, h, w = ys[0].shape
        # pixel_shuffle reads channel c * 4 + (2a + b) as output pixel (c, 2i + a, 2j + b).
        return F.pixel_shuffle(torch.stack(ys, dim=2).reshape(n, 4 * c, h, w), 2)


class FoldedDeconv(nn.Module):
    """``ConvTranspose2d`` + BN + ReLU with the batch norm folded into the transposed convolution."""

    def __init__(self, deconv: nn.ConvTranspose2d, bn: nn.BatchNorm2d):
        super().__init__()
        if deconv.groups != 1:
            raise SegmentationError(
                f"FoldedDeconv supports ungrouped transposed convolutions, got {deconv.groups} groups"
            )
        # ConvTranspose2d weights are (C_in, C_out, kH, kW): the output channels are axis 1.
        self.deconv = _fold_bn(deconv, bn, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.deconv(x))


class SplitConcatConv(nn.Module):
    """``relu(conv(cat([u, s], 1)))`` as ``relu(conv_u(u) + conv_s(s))`` (exact, linear).

    Measured: the quantised convolution on a 512-channel concatenation ran at half the
    speed of two 256-channel ones.
    """

    def __init__(self, folded: nn.Conv2d, channels_u: int):
        super().__init__()
        w = folded.weight.detach()
        self.conv_u = nn.Conv2d(channels_u, folded.out_channels, folded.kernel_size, padding=folded.padding, bias=True)
        self.conv_u.weight.data = w[:, :channels_u].contiguous()
        self.conv_u.bias.data = folded.bias.detach().clone()
        cs = folded.in_channels - channels_u
        self.conv_s = nn.Conv2d(cs, folded.out_channels, folded.kernel_size, padding=folded.padding, bias=False)
        self.conv_s.weight.data = w[:, channels_u:].contiguous()

    def forward(self, u: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        return F.relu(self.conv_u(u) + self.conv_s(s))


class _Bottleneck(nn.Module):
    def __init__(self, block: nn.Module):
        super().__init__()
        self.reduce = ConvReLU(_fold_conv_bn(block.reduce[0], block.reduce[1]))
        self.grouped = ConvReLU(_fold_conv_bn(block.grouped[0], block.grouped[1]))
        self.expand = ConvReLU(_fold_conv_bn(block.expand[0], block.expand[1]), relu=False)
        if isinstance(block.shortcut, nn.Identity):
            self.shortcut: nn.Module = nn.Identity()
        else:
            self.shortcut = ConvReLU(_fold_conv_bn(block.shortcut[0], block.shortcut[1]), relu=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.expand(self.grouped(self.reduce(x))) + self.shortcut(x))


class InferenceNet(nn.Module):
    """The trained network, rewritten for inference; ``forward`` returns the vein probability.

    ``forward(x)``: ``(B, 1, 64, 64)`` float images in [0, 1] -> ``(B, 1, 64, 64)``
    vein probability, equal to ``softmax(model(x), 1)[:, 1:2]`` up to float rounding.
    ``transposed_deconv`` keeps the transposed convolutions (BN folded) instead of the
    phase convolutions, for runtimes with a fast int8 transposed convolution.
    """

    def __init__(self, model: SemiResNeXtUnet, transposed_deconv: bool = False):
        super().__init__()
        m = model.eval()
        up = FoldedDeconv if transposed_deconv else SubPixelDeconv

        def cbr(seq: nn.Sequential) -> ConvReLU:
            return ConvReLU(_fold_conv_bn(seq[0], seq[1]))

        self.conv1 = cbr(m.conv1)
        self.pool = copy.deepcopy(m.pool)
        self.conv2 = nn.Sequential(*[_Bottleneck(b) for b in m.conv2])
        self.conv3 = nn.Sequential(*[_Bottleneck(b) for b in m.conv3])
        self.deconv4 = up(m.deconv4[0], m.deconv4[1])
        self.conv5 = SplitConcatConv(_fold_conv_bn(m.conv5[0], m.conv5[1]), m.deconv4[0].out_channels)
        self.conv6 = cbr(m.conv6)
        self.deconv7 = up(m.deconv7[0], m.deconv7[1])
        self.conv8 = SplitConcatConv(_fold_conv_bn(m.conv8[0], m.conv8[1]), m.deconv7[0].out_channels)
        self.conv9 = cbr(m.conv9)
        self.deconv10 = up(m.deconv10[0], m.deconv10[1])
        self.conv11 = SplitConcatConv(_fold_conv_bn(m.conv11[0], m.conv11[1]), m.deconv10[0].out_channels)
        self.conv12 = cbr(m.conv12)
        head = m.conv13
        self.head = nn.Conv2d(head.in_channels, 1, head.kernel_size, padding=head.padding, bias=True)
        self.head.weight.data = (head.weight.detach()[1] - head.weight.detach()[0])[None]
        self.head.bias.data = (head.bias.detach()[1] - head.bias.detach()[0])[None]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c1 = self.conv1(x)
        c2 = self.conv2(self.pool(c1))
        c3 = self.conv3(c2)
        c6 = self.conv6(self.conv5(self.deconv4(c3), c2))
        c9 = self.conv9(self.conv8(self.deconv7(c6), c1))
        c12 = self.conv12(self.conv11(self.deconv10(c9), x))
        return torch.sigmoid(self.head(c12))


def inference_graph(model: SemiResNeXtUnet, transposed_deconv: bool = False) -> InferenceNet:
    """Exact inference rewrite of ``model`` (see the module docstring); eval mode, no grad."""
    with torch.no_grad():
        net = InferenceNet(model, transposed_deconv).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net


# --------------------------------------------------------------------------------------
# Runners: (B, 1, 64, 64) float32 in [0, 1] -> (B, 64, 64) float32 vein probability
# --------------------------------------------------------------------------------------


def eager_runner(model: SemiResNeXtUnet) -> Runner:
    """Plain eager fp32 PyTorch on the model as trained: the reference."""
    model = model.eval()

    def run(batch: np.ndarray) -> np.ndarray:
        out = np.empty((batch.shape[0], batch.shape[2], batch.shape[3]), np.float32)
        with torch.inference_mode():
            # Frame by frame, as live: a large batch would only raise peak memory.
            for i in range(batch.shape[0]):
                logits = model(torch.from_numpy(batch[i : i + 1]))
                out[i] = torch.softmax(logits, dim=1)[0, 1].numpy()
        return out

    return run


def bf16_runner(model: SemiResNeXtUnet) -> Runner:
    """Folded graph, bf16 autocast, channels_last (oneDNN uses AVX-512 BF16 / AMX where present)."""
    net = inference_graph(model).to(memory_format=torch.channels_last)

    def run(batch: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(batch).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            return net(x).float()[:, 0].contiguous().numpy()

    return run


def _content_key(model: nn.Module, calibration: np.ndarray | None, variant: str) -> str:
    import onnxruntime

    h = hashlib.sha256()
    h.update(f"{RECIPE_VERSION}|{variant}|{onnxruntime.__version__}|{torch.__version__}".encode())
    for key, t in sorted(model.state_dict().items()):
        h.update(key.encode())
        h.update(t.detach().cpu().contiguous().float().numpy().tobytes())
    if calibration is not None:
        h.update(np.ascontiguousarray(calibration, np.float32).tobytes())
    return h.hexdigest()[:24]


def export_onnx(net: nn.Module, path: Path, example: torch.Tensor | None = None) -> None:
    """Write ``net`` as ONNX (opset 17, the fixed input shape of ``example``, default (1, 1, 64, 64))."""
    example = torch.zeros(1, 1, INPUT_SIZE_PX, INPUT_SIZE_PX) if example is None else example
    with warnings.catch_warnings():
        # The TorchScript exporter is deprecated in favour of torch.export, but it is
        # ~5x faster and needs no onnxscript; fall back to the new one if it is gone.
        warnings.simplefilter("ignore")
        try:
            torch.onnx.export(
                net, (example,), str(path), dynamo=False, input_names=["image"], output_names=["prob"], opset_version=17
            )
        except Exception as exc:  # noqa: BLE001 - any exporter failure: try the other exporter
            log.info("TorchScript ONNX export failed (%s); trying torch.export-based exporter", exc)
            torch.onnx.export(net, (example,), str(path), dynamo=True, input_names=["image"], output_names=["prob"])


class _Calibration:
    """ONNX Runtime calibration reader over (N, ...) float32 inputs, one at a time."""

    def __init__(self, frames: np.ndarray, input_name: str):
        self._items = iter([{input_name: frames[i : i + 1]} for i in range(frames.shape[0])])

    def get_next(self):
        return next(self._items, None)

    def rewind(self):  # pragma: no cover - only some ORT versions call it
        pass


def _fp32_node_names(onnx_path: Path) -> list[str]:
    """Nodes kept in fp32: the first convolution (raw image), the head and its sigmoid.

    The head's logits stay fp32 so the probability keeps its full range: quantised, the
    calibrated logit range clipped high probabilities and lowered every confidence (the
    binarised mask was unchanged). This costs ~0.35 ms of one core.
    """
    import onnx

    graph = onnx.load(str(onnx_path), load_external_data=False).graph
    convs = [n.name for n in graph.node if n.op_type == "Conv"]
    sigmoids = [n.name for n in graph.node if n.op_type == "Sigmoid"]
    return (convs[:1] + convs[-1:] if convs else []) + sigmoids


def quantize_qdq(
    fp32: Path,
    out: Path,
    calibration: np.ndarray,
    input_name: str,
    exclude: Callable[[Path], list[str]] | None = None,
) -> None:
    """Static int8 quantisation of the ONNX file ``fp32`` into ``out`` (the recipe above).

    ``exclude(pre_processed_path)`` names the nodes kept in float.
    """
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    pre = out.with_name(out.stem + "-pre.onnx")
    quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
    quantize_static(
        str(pre),
        str(out),
        _Calibration(np.ascontiguousarray(calibration, np.float32), input_name),
        # QDQ, not QOperator: QOperator ran ~3.5 % faster (one core) but flipped 0.40 %
        # of binarised pixels against eager fp32 where QDQ flipped 0.28 %.
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        nodes_to_exclude=exclude(pre) if exclude is not None else [],
        # Moving average of the per-frame activation ranges (frames are fed one
        # by one): on simulated validation frames it flipped 0.10 % of binarised
        # pixels against eager fp32, plain min/max 0.34 %, 99.99th percentile 0.23 %.
        extra_options={"CalibMovingAverage": True},
    )


def build_onnx_model(
    model: SemiResNeXtUnet,
    quantize: bool,
    calibration: np.ndarray | None = None,
    cache_dir: Path | None = None,
    transposed_deconv: bool = False,
) -> bytes:
    """ONNX bytes of the folded graph, int8-quantised when ``quantize`` (cached on disk).

    Parameters
    ----------
    calibration : ndarray, shape (N, 1, 64, 64), float32 in [0, 1]
        Frames the activation ranges are calibrated on (required when ``quantize``).
    cache_dir : Path, optional
        Where quantised models are kept; default :func:`default_cache_dir`. An unwritable
        cache is skipped with a log line.
    transposed_deconv : bool
        Keep the transposed convolutions (for OpenVINO) instead of phase convolutions.
    """
    if quantize and (calibration is None or calibration.ndim != 4 or calibration.shape[0] < 1):
        raise SegmentationError("int8 quantisation needs calibration frames of shape (N, 1, 64, 64), N >= 1")
    variant = ("int8" if quantize else "fp32") + ("-tdeconv" if transposed_deconv else "")
    key = _content_key(model, calibration if quantize else None, variant)
    cache_dir = default_cache_dir() if cache_dir is None else Path(cache_dir)
    cached = cache_dir / f"segmentation-onnx-{variant}-{key}.onnx"
    if cached.is_file():
        try:
            data = cached.read_bytes()
            touch(cached)
            return data
        except OSError as exc:
            log.info("cannot read cached %s (%s); rebuilding", cached, exc)
    data = _build_in_child(model, quantize, calibration, transposed_deconv)
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        tmp_path = cached.with_name(cached.name + f".{os.getpid()}.tmp")
        tmp_path.write_bytes(data)
        tmp_path.replace(cached)
        prune_cache(cache_dir)
    except OSError as exc:
        log.info("cannot write the model cache %s (%s); continuing without it", cache_dir, exc)
    return data


def _build_onnx_bytes(
    model: SemiResNeXtUnet, quantize: bool, calibration: np.ndarray | None, transposed_deconv: bool
) -> bytes:
    """Export (and quantise) the folded graph in this process; no cache."""
    net = inference_graph(model, transposed_deconv)
    with tempfile.TemporaryDirectory(prefix="venibot-onnx-") as tmp:
        fp32 = Path(tmp) / "fp32.onnx"
        export_onnx(net, fp32)
        out = fp32
        if quantize:
            out = Path(tmp) / "int8.onnx"
            quantize_qdq(fp32, out, calibration, "image", exclude=_fp32_node_names)
        return out.read_bytes()


def _build_in_child(
    model: SemiResNeXtUnet, quantize: bool, calibration: np.ndarray | None, transposed_deconv: bool
) -> bytes:
    """:func:`_build_onnx_bytes` in a fresh Python process, else (it fails) in this one.

    Export and calibration hold every activation of the calibration frames and the
    exporter's own state: built in-process they raised the segmenter's peak resident memory
    from 503 MB to 648 MB on a first run (empty cache; two AVX-512 cores, 2026-12-19), over
    the 600 MB budget. The child takes the weights as safetensors and the frames as ``.npy``
    (no pickle) and writes the ONNX file; the parent only reads it.
    """
    from safetensors.torch import save_file

    if not BUILD_IN_CHILD or getattr(sys, "frozen", False) or not sys.executable:  # already a child, or no Python
        return _build_onnx_bytes(model, quantize, calibration, transposed_deconv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="venibot-build-") as tmp:
        folder = Path(tmp)
        try:
            save_file(
                {k: v.detach().contiguous() for k, v in model.state_dict().items()}, str(folder / "model.safetensors")
            )
            if quantize:
                np.save(folder / "calibration.npy", np.ascontiguousarray(calibration, np.float32), allow_pickle=False)
            root = str(ROOT)  # the checkout or install holding this `app` package
            env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
            cmd = [sys.executable, "-m", "app.segmentation.runtime", "build", str(folder)]
            cmd += (["--quantize"] if quantize else []) + (["--transposed-deconv"] if transposed_deconv else [])
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, env=env, cwd=root)
            if proc.returncode == 0:
                data = (folder / "model.onnx").read_bytes()
                log.info("segmentation engine built in a child process in %.1f s", time.perf_counter() - t0)
                return data
            reason = f"exit {proc.returncode}: {proc.stderr.strip()[-300:]}"
        except (OSError, subprocess.SubprocessError) as exc:
            reason = str(exc)
    log.warning("building the segmentation engine in a child process failed (%s); building in this one", reason)
    return _build_onnx_bytes(model, quantize, calibration, transposed_deconv)


def _child_main(argv: list[str]) -> int:
    """``python -m app.segmentation.runtime build FOLDER [--quantize] [--transposed-deconv]``."""
    import argparse

    from safetensors.torch import load_file

    parser = argparse.ArgumentParser(prog="python -m app.segmentation.runtime")
    parser.add_argument("verb", choices=["build"])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--quantize", action="store_true")
    parser.add_argument("--transposed-deconv", action="store_true")
    args = parser.parse_args(argv)
    model = SemiResNeXtUnet()
    model.load_state_dict(load_file(str(args.folder / "model.safetensors")), strict=True)
    calibration = np.load(args.folder / "calibration.npy", allow_pickle=False) if args.quantize else None
    data = _build_onnx_bytes(model.eval(), args.quantize, calibration, args.transposed_deconv)
    (args.folder / "model.onnx").write_bytes(data)
    return 0


def _thread_counts(threads: int | None) -> set[int]:
    return {threads} if threads else {torch.get_num_threads(), 1}


def onnx_runner(
    model: SemiResNeXtUnet,
    quantize: bool,
    calibration: np.ndarray | None = None,
    cache_dir: Path | None = None,
    threads: int | None = None,
) -> AdaptiveThreads:
    """ONNX Runtime on the folded graph (int8 when ``quantize``).

    With ``threads`` unset, sessions with torch's thread count and with one thread are
    both built and :class:`AdaptiveThreads` picks per frame; ``threads=N`` fixes it.
    """
    import onnxruntime  # noqa: F401 - fail here, before the export, when it is missing

    data = build_onnx_model(model, quantize, calibration, cache_dir)
    return onnx_engine(data, tuple(_thread_counts(threads)))


def openvino_runner(
    model: SemiResNeXtUnet,
    calibration: np.ndarray,
    cache_dir: Path | None = None,
    threads: int | None = None,
) -> AdaptiveThreads:
    """OpenVINO on the int8 QDQ model with transposed convolutions kept.

    Float layers run in bf16 where the CPU has AVX-512 BF16 (``INFERENCE_PRECISION_HINT``),
    else fp32. Threads as in :func:`onnx_runner`. Measured (idle, one frame, p50): 4.7 ms
    on two threads against 5.8 ms for the phase-convolution graph.
    """
    import openvino  # noqa: F401 - fail here, before the export, when it is missing

    data = build_onnx_model(model, True, calibration, cache_dir, transposed_deconv=True)
    return openvino_engine(data, tuple(_thread_counts(threads)))


def int8_conv_throughput_gmac_s(
    channels: int = 256, side_px: int = 16, threads: int = 2, repeats: int = 200, seed: int = 0
) -> float:
    """Multiply-accumulates per second (1e9) of OpenVINO int8 on two dense 3 x 3 convolutions.

    A probe of what this CPU's int8 kernels reach on the network's own kind of layer
    (default: conv5/conv6's shape, ``channels`` in and out at ``side_px``), quantised with
    :func:`quantize_qdq` and run with :func:`openvino_config`; p50 of ``repeats`` calls.
    Divide :func:`~app.segmentation.model.multiply_accumulates` by it for the time the
    network needs at that rate.
    """
    import openvino as ov

    gen = torch.Generator().manual_seed(seed)
    net = nn.Sequential(
        nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(), nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU()
    ).eval()
    x = torch.rand(1, channels, side_px, side_px, generator=gen)
    calib = torch.rand(8, channels, side_px, side_px, generator=gen).numpy()
    with tempfile.TemporaryDirectory(prefix="venibot-int8-probe-") as tmp:
        fp32, out = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        export_onnx(net, fp32, x)
        quantize_qdq(fp32, out, calib, "image")
        core = ov.Core()
        request = core.compile_model(
            core.read_model(str(out)), "CPU", openvino_config(core, threads)
        ).create_infer_request()
    image = request.get_input_tensor().data
    image[...] = x.numpy()
    for _ in range(10):
        request.infer()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        request.infer()
        times.append(time.perf_counter() - t)
    macs = 2 * side_px * side_px * channels * 9 * channels
    return macs / float(np.median(times)) / 1e9


def make_runner(
    model: SemiResNeXtUnet,
    backend: Backend | str = "auto",
    calibration: np.ndarray | None = None,
    cache_dir: Path | None = None,
    probe: np.ndarray | None = None,
) -> tuple[Runner, Backend]:
    """Build a runner for ``backend``, or the first of :data:`FALLBACK_CHAIN` that works.

    Parameters
    ----------
    backend : Backend or str
        A :class:`Backend` (or its value), or ``"auto"``.
    calibration : ndarray, shape (N, 1, 64, 64), optional
        Frames for int8 calibration; without them the int8 back-ends are skipped.
    probe : ndarray, shape (N, 1, 64, 64), optional
        Frames on which each candidate is checked against eager fp32 (mean |Δp| within
        :data:`MAX_PROBE_DIFF`); default: the calibration frames, else none.

    Returns
    -------
    runner, backend : the callable and the back-end it uses

    Raises
    ------
    SegmentationError
        If a named back-end cannot be built (e.g. onnxruntime missing) or fails its probe.
    """
    runner, chosen, _ = build_engine(model, backend, calibration, cache_dir, probe)
    return runner, chosen


def build_engine(
    model: SemiResNeXtUnet,
    backend: Backend | str = "auto",
    calibration: np.ndarray | None = None,
    cache_dir: Path | None = None,
    probe: np.ndarray | None = None,
) -> tuple[Runner, Backend, EngineRecord | None]:
    """:func:`make_runner`, with the record a warm start can reopen the engine from.

    The record (:class:`~app.segmentation.engines.EngineRecord`) is None for the torch
    back-ends and when there was no probe to validate on.
    """
    if backend == "auto":
        chain: tuple[Backend, ...] = FALLBACK_CHAIN
    else:
        try:
            chain = (Backend(backend) if not isinstance(backend, Backend) else backend,)
        except ValueError:
            choices = ", ".join(["auto"] + [b.value for b in Backend])
            raise SegmentationError(f"unknown segmentation back-end {backend!r}; choose one of {choices}") from None
    reference = eager_runner(model)
    probe = probe if probe is not None else calibration
    expected = None
    if probe is not None:
        # A few frames suffice to catch a broken export; more would only raise peak memory.
        probe = np.ascontiguousarray(probe[:PROBE_FRAMES], np.float32)
        expected = reference(probe)
    failures: list[str] = []
    for candidate in chain:
        try:
            if candidate is Backend.TORCH_FP32:
                return reference, candidate, None
            if candidate in INT8_BACKENDS and calibration is None:
                raise SegmentationError("no calibration frames given")
            if candidate is Backend.TORCH_BF16 and not torch.backends.mkldnn.is_available():
                raise SegmentationError("oneDNN is not available in this torch build")
            if candidate is Backend.TORCH_BF16 and backend == "auto" and not native_bf16():
                raise SegmentationError("no native bfloat16 on this CPU (emulated bf16 is slower than fp32)")
            if candidate is Backend.OPENVINO_INT8:
                runner = openvino_runner(model, calibration, cache_dir)
            elif candidate in (Backend.ONNX_INT8, Backend.ONNX_FP32):
                runner = onnx_runner(model, candidate is Backend.ONNX_INT8, calibration, cache_dir)
            else:
                runner = bf16_runner(model)
            if probe is None:
                return runner, candidate, None
            diff = probe_difference(runner, probe, expected)
            if not diff <= MAX_PROBE_DIFF[candidate]:
                raise SegmentationError(
                    f"disagrees with eager fp32 by mean |Δp| {diff:.4f} > {MAX_PROBE_DIFF[candidate]}"
                )
            record = None
            if isinstance(runner, AdaptiveThreads) and runner.onnx is not None:
                record = EngineRecord(candidate, runner.thread_counts, runner.onnx, probe, expected)
            return runner, candidate, record
        except (ImportError, OSError, RuntimeError, ValueError, SegmentationError) as exc:
            failures.append(f"{candidate.value}: {exc}")
            log.info("segmentation back-end %s unavailable: %s", candidate.value, exc)
            if len(chain) == 1:
                raise SegmentationError(
                    f"segmentation back-end {candidate.value} cannot run here: {exc}; use --backend auto"
                ) from None
    raise SegmentationError("no segmentation back-end works: " + "; ".join(failures))  # pragma: no cover


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))

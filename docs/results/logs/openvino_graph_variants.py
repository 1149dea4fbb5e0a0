"""Inference-graph variants under OpenVINO int8, timed interleaved on one machine.

- ``base``: the shipped recipe (transposed convolutions kept, one-channel float head);
- ``pad8``: the head computed as 8 output channels (7 zero) and sliced, in case a
  one-channel convolution runs far below the kernels' rate;
- ``phase``: each transposed convolution as four phase convolutions + pixel shuffle;
- ``phase_pad8``: both.

Also the share of binarised pixels each flips against the fp32 inference graph on 64
calibration frames. Usage: python docs/results/logs/openvino_graph_variants.py
"""

import collections
import tempfile
import time
from pathlib import Path

import numpy as np
import openvino as ov
import torch
from torch import nn

from app.segmentation import runtime as rt
from app.segmentation.augment import resize_frames
from app.segmentation.inference import simulated_calibration_frames
from app.segmentation.weights import load_model


class PaddedHead(nn.Module):
    """``head`` (C -> 1) as C -> ``k`` with zero extra channels, channel 0 returned."""

    def __init__(self, head: nn.Conv2d, k: int = 8):
        super().__init__()
        self.conv = nn.Conv2d(head.in_channels, k, head.kernel_size, padding=head.padding, bias=True)
        self.conv.weight.data.zero_()
        self.conv.bias.data.zero_()
        self.conv.weight.data[:1] = head.weight.data
        self.conv.bias.data[:1] = head.bias.data

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)[:, :1]


def build(model, calibration: np.ndarray, transposed: bool, pad: int) -> bytes:
    net = rt.inference_graph(model, transposed)
    if pad:
        with torch.no_grad():
            net.head = PaddedHead(net.head, pad)
    with tempfile.TemporaryDirectory() as tmp:
        fp32, out = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        rt.export_onnx(net, fp32)
        rt.quantize_qdq(fp32, out, calibration, "image", exclude=rt._fp32_node_names)
        return out.read_bytes()


def main() -> None:
    torch.manual_seed(0)
    model = load_model(None)
    calibration = resize_frames(np.asarray(simulated_calibration_frames(), np.float32)).numpy()
    with torch.no_grad():
        reference = rt.inference_graph(model, True)(torch.from_numpy(calibration[:64])).numpy()[:, 0]
    core = ov.Core()
    variants = {"base": (True, 0), "pad8": (True, 8), "phase": (False, 0), "phase_pad8": (False, 8)}
    requests = {}
    for name, (transposed, pad) in variants.items():
        compiled = core.compile_model(core.read_model(build(model, calibration, transposed, pad)), "CPU",
                                      rt.openvino_config(core, 2))  # fmt: skip
        request = compiled.create_infer_request()
        probs = []
        for i in range(64):
            request.get_input_tensor().data[...] = calibration[i : i + 1]
            request.infer()
            probs.append(request.get_output_tensor().data[0, 0].copy())
        flips = float(np.mean((np.stack(probs) >= 0.5) != (reference >= 0.5)))
        requests[name] = (compiled, request, flips)
    times = collections.defaultdict(list)
    for _ in range(12):  # rounds, interleaved
        for name, (_, request, _) in requests.items():
            image = request.get_input_tensor().data
            for rep in range(60):
                image[...] = calibration[rep % 64 : rep % 64 + 1]
                t = time.perf_counter()
                request.infer()
                if rep >= 10:
                    times[name].append(time.perf_counter() - t)
    for name, ts in times.items():
        print(f"{name:10s} p50 {np.median(ts) * 1e3:.3f} ms  p10 {np.percentile(ts, 10) * 1e3:.3f} ms  "
              f"flipped pixels {requests[name][2]:.5f}")  # fmt: skip


if __name__ == "__main__":
    main()

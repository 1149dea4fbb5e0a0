"""Per-layer OpenVINO profile (PERF_COUNT) of the default weights' int8 graph, two threads.

Usage: python docs/results/logs/openvino_layer_profile.py [FRAMES]
Prints the p50 of whole inferences and the mean time of the 40 slowest layers.
"""

import collections
import sys
import time

import numpy as np
import openvino as ov

from app.segmentation import runtime as rt
from app.segmentation.augment import resize_frames
from app.segmentation.inference import simulated_calibration_frames
from app.segmentation.weights import load_model


def main(n: int = 200) -> None:
    calibration = resize_frames(np.asarray(simulated_calibration_frames(), np.float32)).numpy()
    data = rt.build_onnx_model(load_model(None), True, calibration, None, transposed_deconv=True)
    core = ov.Core()
    config = {**rt.openvino_config(core, 2), "PERF_COUNT": True}
    request = core.compile_model(core.read_model(data), "CPU", config).create_infer_request()
    request.get_input_tensor().data[...] = calibration[:1]
    for _ in range(30):
        request.infer()
    per_layer: dict[str, float] = collections.defaultdict(float)
    kinds: dict[str, tuple[str, str]] = {}
    times = []
    for _ in range(n):
        t = time.perf_counter()
        request.infer()
        times.append(time.perf_counter() - t)
        for p in request.profiling_info:
            per_layer[p.node_name] += p.real_time.total_seconds() * 1e3 / n
            kinds[p.node_name] = (p.node_type, p.exec_type)
    print(f"p50 {np.median(times) * 1e3:.2f} ms; sum of layers {sum(per_layer.values()):.2f} ms")
    for name, ms in sorted(per_layer.items(), key=lambda kv: -kv[1])[:40]:
        print(f"{ms:6.3f} ms  {kinds[name][0]:24s} {kinds[name][1]:22s} {name[:60]}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)

"""Which layers, kept in float, bring the int8 engine closer to fp32 on faint lumens? (Session 22.)

Builds the OpenVINO int8 model in-process (cold cache in a temporary folder) with the first
k convolutions and the last m kept in float, then scores the 10 / 6 dB plain-speckle cells of
contrast_size_sweep.py, the first 400 val2 frames and the network's p50 over 100 frames.
Printed only; the shipped recipe keeps (1, 1).

    .venv/bin/python docs/results/logs/float_tail_probe.py > docs/results/logs/float_tail_probe_s22.log
"""

import os
import tempfile

import numpy as np
import onnx
from contrast_size_sweep import CONTRASTS_DB, PER_CELL, SEMI_AXES, score, speckle_frame, summary

import app.segmentation.runtime as rt
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice

rt._build_in_child = rt._build_onnx_bytes  # in-process so the patched exclusion applies
orig = rt._fp32_node_names


def make(k_first, k_last):
    def names(p):
        g = onnx.load(str(p), load_external_data=False).graph
        convs = [n.name for n in g.node if n.op_type in ("Conv", "ConvTranspose")]
        sig = [n.name for n in g.node if n.op_type == "Sigmoid"]
        return convs[:k_first] + convs[len(convs) - k_last :] + sig

    return names


rng = np.random.default_rng(2212)
cells = [(c, s, [speckle_frame(rng, c, s) for _ in range(PER_CELL)]) for c in CONTRASTS_DB for s in SEMI_AXES]
cells = [x for x in cells if x[0] in (-10.0, -6.0)]
d = np.load("data/sim_val2_s23.npz")
vf, vm = d["frames"][:400], d["masks"][:400]
vein = vm.reshape(len(vm), -1).any(1)
g = None
for k_first, k_last in [(1, 1), (1, 2), (1, 3), (1, 4), (1, 6)]:
    rt._fp32_node_names = make(k_first, k_last)
    os.environ["VENIBOT_CACHE_DIR"] = tempfile.mkdtemp()
    seg = Segmenter("default", backend="openvino-int8")
    out = []
    for _c, s, fr in cells:
        r = summary([score(seg, i, m) for i, m in fr])
        out.append((s, r["found"], r["accepted"], round(r["mean_dsc_found"] or 0, 2)))
    res = [seg.segment(f) for f in vf]
    dd = np.mean([dice(r.mask, m) if r.mask.any() else 0.0 for r, m, v in zip(res, vm, vein, strict=False) if v])
    fp = np.mean([r.mask.any() for r, v in zip(res, vein, strict=False) if not v])
    t = [seg.segment(vf[i % 50]).timings_ms["network"] for i in range(150)]
    print((k_first, k_last), out, f"val2[:400] DSC {dd:.4f} FP {fp:.3f} net p50 {np.median(t[50:]):.2f} ms", flush=True)

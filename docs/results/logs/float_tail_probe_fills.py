"""The float-tail variant (1, 3) of float_tail_probe.py against the shipped (1, 1), and eager
fp32, on filled-lumen phantoms and the pymust test frames (seed 12). Session 22; printed only.

    .venv/bin/python docs/results/logs/float_tail_probe_fills.py > docs/results/logs/float_tail_probe_fills_s22.log
"""

import os
import tempfile

import numpy as np
import onnx
from contrast_size_sweep import FILL_BINS_DB, filled_phantom, score, summary

import app.segmentation.runtime as rt
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice

rt._build_in_child = rt._build_onnx_bytes


def make(k_last):
    def names(p):
        g = onnx.load(str(p), load_external_data=False).graph
        convs = [n.name for n in g.node if n.op_type in ("Conv", "ConvTranspose")]
        if k_last == 3:
            print("float tail", convs[-3:])
        return convs[:1] + convs[len(convs) - k_last :] + [n.name for n in g.node if n.op_type == "Sigmoid"]

    return names


prng = np.random.default_rng(9022)
ph = [filled_phantom(prng) for _ in range(400)]
pm = np.load("docs/results/logs/pymust_frames_s12.npz")
pf, pmask = pm["frames"], pm["masks"]
pv = pmask.reshape(len(pmask), -1).any(1)
for k_last in (1, 3, "torch-fp32"):
    if k_last != "torch-fp32":
        rt._fp32_node_names = make(k_last)
        os.environ["VENIBOT_CACHE_DIR"] = tempfile.mkdtemp()
    seg = Segmenter("default", backend="openvino-int8" if k_last != "torch-fp32" else "torch-fp32")
    sc = [(f, score(seg, i, m)) for i, m, f in ph if f is not None]
    fills = [(lo, summary([s for f, s in sc if lo <= f < hi])) for lo, hi in FILL_BINS_DB]
    res = [seg.segment(f) for f in pf]
    found = sum(bool(r.mask.any()) for r, v in zip(res, pv, strict=False) if v)
    acc = sum(bool(r.accepted) for r, v in zip(res, pv, strict=False) if v)
    dd = np.mean([dice(r.mask, m) for r, m, v in zip(res, pmask, pv, strict=False) if v])
    fm = sum(bool(r.mask.any()) for r, v in zip(res, pv, strict=False) if not v)
    print(
        k_last,
        "fills",
        [(lo, x["found"], x["accepted"], round(x["mean_dsc_found"], 3)) for lo, x in fills],
        f"pymust found {found} acc {acc} DSC {dd:.3f} false masks {fm}",
        flush=True,
    )

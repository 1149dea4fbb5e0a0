"""Does a darker or brighter frame change round 18's misses? (session 27)

Every frame of test sets s22 and s27 shifted by a constant grey offset (clipped to 0-255),
segmented through the engine; misses and false positives per set, and misses on volunteer 6
of each set (s22's volunteer 6, gain -4.7 dB, holds 23 of round 18's 63 test misses).

    .venv/bin/python docs/results/logs/grey_offset_probe.py
"""

import numpy as np

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter

seg = Segmenter("resources/models/venibot_semi_resnext_unet.safetensors")
for s in (22, 27):
    ds = load_dataset(f"data/sim_test_s{s}.npz")
    vein = ds.masks.reshape(len(ds), -1).any(1)
    hard = ds.volunteer == 6
    for d in (-10, 0, 10, 20):
        frames = np.clip(ds.frames.astype(np.int16) + d, 0, 255).astype(np.uint8)
        det = np.array([seg.segment(f).mask.any() for f in frames])
        print(s, "delta", d, "miss", int((vein & ~det).sum()), "FP", int((~vein & det).sum()),
              "v6 miss", int((vein & ~det & hard).sum()), "of", int((vein & hard).sum()), flush=True)  # fmt: skip

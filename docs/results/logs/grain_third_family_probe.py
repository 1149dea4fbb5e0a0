"""A third speckle family, made after the grain rule was fixed: does the rule help or harm?

The external phantoms' anatomy (``external_phantom_probe.phantom``), with speckle from a
point-spread function *short* laterally (lateral sigma 0.45 px, axial 0.8 px: fine lateral
grain, not white) and hypoechoic rather than anechoic lumens (blood 10-20 dB under the
tissue, log-uniform), no bright wall. 160 frames at 70 x 70, a quarter vein-free, seed 11.
Through the engine (default weights), grain matching on and off.

    .venv/bin/python docs/results/logs/grain_third_family_probe.py OUT.json
"""

import json
import sys

import cv2
import numpy as np
import torch

from app.segmentation.inference import Segmenter

sys.path.insert(0, "docs/results/logs")
import external_phantom_probe as E  # noqa: E402
import grain_matching_eval as G  # noqa: E402


def frame(rng: np.random.Generator, size: int = 70) -> tuple[np.ndarray, np.ndarray]:
    dz, dx = E.FOV_MM[0] / size, E.FOV_MM[1] / size
    z = (np.arange(size) + 0.5)[:, None] * dz
    x = (np.arange(size) + 0.5)[None, :] * dx - E.FOV_MM[1] / 2
    fat_end = rng.uniform(2.0, 4.0)
    echo = np.where(z < rng.uniform(0.8, 1.5), 2.5, np.where(z < fat_end, rng.uniform(0.35, 0.6), 1.0)) * np.ones_like(
        x
    )
    echo = np.where(np.abs(z - fat_end) < 0.25, 2.0, echo)
    mask = np.zeros((size, size), np.uint8)
    if rng.random() >= 0.25:
        a, b = rng.uniform(1.0, 3.0), rng.uniform(0.5, 2.2)
        cz, cx = rng.uniform(max(3.0, fat_end - 1.0), 12.0), rng.uniform(-E.FOV_MM[1] / 2 + a, E.FOV_MM[1] / 2 - a)
        inside = ((x - cx) / a) ** 2 + ((z - cz) / b) ** 2 < 1.0
        mask = inside.astype(np.uint8)
        echo = np.where(inside, echo * 10 ** (-rng.uniform(1.0, 2.0)), echo)  # 10-20 dB under the tissue
    amp = np.sqrt(echo)
    iq = (rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size))) * amp
    k = lambda s: cv2.getGaussianKernel(2 * int(np.ceil(3 * s)) + 1, s)  # noqa: E731
    env = np.hypot(cv2.sepFilter2D(iq.real, -1, k(0.45), k(0.8)), cv2.sepFilter2D(iq.imag, -1, k(0.45), k(0.8)))
    env = env / env.mean() + 0.02 * np.abs(rng.normal(size=env.shape))
    db = 20 * np.log10(env)
    dyn = rng.uniform(35, 45)
    top = np.percentile(db, 99.5)
    return (np.clip((db - (top - dyn)) / dyn, 0, 1) * 255).astype(np.uint8), mask


def main(out: str) -> None:
    torch.set_num_threads(2)
    rng = np.random.default_rng(11)
    pairs = [frame(rng) for _ in range(160)]
    frames, masks = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    report = {}
    for on in (False, True):
        key = "grain_matching_on" if on else "grain_matching_off"
        report[key] = G.figures(Segmenter(grain_matching=on), frames, masks)
        print(key, report[key], flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

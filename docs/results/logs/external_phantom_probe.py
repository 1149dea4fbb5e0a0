"""Vein phantoms from a second, deliberately different image model, through the engine.

Not the project's simulator: no anatomy, no pressure, no TGC model. Each frame is a
layered echogenicity map (bright skin line, darker fat, textured muscle, a fascia line)
with an anechoic elliptic vein and a bright wall, turned into speckle in one of three ways:

``fine 70x70``
    Rayleigh speckle per pixel (no point-spread function), log compression.
``coarse 70x70``
    Complex scatterers convolved with an anisotropic Gaussian PSF (axial sigma 0.6 px,
    lateral 1.6 px), envelope, log compression: longer lateral speckle than ours.
``coarse 128x128``
    The same physics on a 0.164 mm grid (the same field of view), so a vein spans ~1.9x
    the pixels.

A quarter of the frames have no vein. Vein half-width 1-3 mm, half-height 0.5-2.2 mm (full height >= 1 mm: clearly resolved),
centre depth 3-12 mm, over a 11.5 mm x 24 mm field of view. Fixed seed.

    .venv/bin/python docs/results/logs/external_phantom_probe.py OUT.json NAME=WEIGHTS [NAME=WEIGHTS ...]
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice

FOV_MM = (24.0, 11.5)  # depth, width
FRAMES_PER_FAMILY = 160


def phantom(rng: np.random.Generator, size: int, family: str) -> tuple[np.ndarray, np.ndarray]:
    dz, dx = FOV_MM[0] / size, FOV_MM[1] / size
    z = (np.arange(size) + 0.5)[:, None] * dz
    x = (np.arange(size) + 0.5)[None, :] * dx - FOV_MM[1] / 2
    skin = rng.uniform(0.8, 1.5)
    fat_end = rng.uniform(2.0, 4.0)
    echo = np.where(z < skin, 2.5, np.where(z < fat_end, rng.uniform(0.35, 0.6), 1.0)) * np.ones_like(x)
    fascia = np.abs(z - fat_end) < 0.25
    echo = np.where(fascia, 2.0, echo)
    muscle = z >= fat_end
    stripes = 1.0 + 0.35 * np.sin(2 * np.pi * (z + 0.3 * x) / rng.uniform(1.0, 2.5) + rng.uniform(0, 6.3))
    echo = np.where(muscle & ~fascia, echo * stripes, echo)
    mask = np.zeros((size, size), np.uint8)
    if rng.random() >= 0.25:
        a, b = rng.uniform(1.0, 3.0), rng.uniform(0.5, 2.2)
        cz = rng.uniform(max(3.0, fat_end - 1.0), 12.0)
        cx = rng.uniform(-FOV_MM[1] / 2 + a, FOV_MM[1] / 2 - a)
        r = np.sqrt(((x - cx) / a) ** 2 + ((z - cz) / b) ** 2)
        mask = (r < 1.0).astype(np.uint8)
        wall = (r >= 1.0) & (r < 1.0 + 0.35 / min(a, b))
        echo = np.where(mask > 0, 0.002, np.where(wall, 1.8, echo))  # blood: ~-27 dB
        echo = np.where((r >= 1.0) & (z > cz) & (np.abs(x - cx) < a), echo * 1.25, echo)  # enhancement
    amp = np.sqrt(echo)
    iq = (rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size))) * amp
    if family == "fine":
        env = np.abs(iq)
    else:
        sz, sx = 0.6 * size / 70, 1.6 * size / 70  # sigmas in pixels of this grid
        k = lambda s: cv2.getGaussianKernel(int(6 * s) | 1, s)  # noqa: E731
        re = cv2.sepFilter2D(iq.real, -1, k(sx), k(sz))
        im = cv2.sepFilter2D(iq.imag, -1, k(sx), k(sz))
        env = np.hypot(re, im)
        env /= np.sqrt((k(sx) ** 2).sum() * (k(sz) ** 2).sum())
    env *= np.exp(-0.04 * z)  # imperfect depth compensation
    env += 0.02 * np.abs(rng.normal(size=env.shape) + 1j * rng.normal(size=env.shape))  # noise floor
    db = 20 * np.log10(env)
    dyn = rng.uniform(32, 45)
    top = np.percentile(db, 99.5)
    img = np.clip((db - (top - dyn)) / dyn, 0, 1) * 255 * rng.uniform(0.7, 1.0)
    return img.astype(np.uint8), mask


FAMILIES = {"fine 70x70": (70, "fine"), "coarse 70x70": (70, "coarse"), "coarse 128x128": (128, "coarse")}


def main(out: str, *candidates: str) -> None:
    torch.set_num_threads(1)
    sets = {}
    for name, (size, family) in FAMILIES.items():
        rng = np.random.default_rng(7)
        pairs = [phantom(rng, size, family) for _ in range(FRAMES_PER_FAMILY)]
        sets[name] = (np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]))
    frames_file = Path(out).with_name("external_phantom_frames.npz")  # fixed seed: the same frames every run
    if not frames_file.exists():
        np.savez_compressed(frames_file, **{k.replace(" ", "_"): v[0] for k, v in sets.items()})
    report = {}
    for c in candidates:
        cname, weights = c.split("=", 1)
        seg = Segmenter(weights)
        report[cname] = {"weights": weights, "role": seg.role, "backend": seg.backend.value}
        for name, (frames, masks) in sets.items():
            vein = masks.reshape(len(masks), -1).any(1)
            res = [seg.segment(f) for f in frames]
            det = np.array([r.mask.any() for r in res])
            d = [dice(res[i].mask, masks[i]) for i in np.nonzero(vein)[0]]
            row = {"vein_frames": int(vein.sum()), "vein_free_frames": int((~vein).sum()), "dice": float(np.mean(d)),
                   "failure_rate": float((~det[vein]).mean()), "false_positive_rate": float(det[~vein].mean()),
                   "accepted_vein_free": int(sum(r.accepted for r, v in zip(res, vein, strict=True) if not v))}  # fmt: skip
            report[cname][name] = row
            print(f"{cname:8s} {name:15s} DSC {row['dice']:.3f} failures {row['failure_rate']:.3f} "
                  f"FP {row['false_positive_rate']:.3f} (accepted vein-free {row['accepted_vein_free']})", flush=True)  # fmt: skip
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

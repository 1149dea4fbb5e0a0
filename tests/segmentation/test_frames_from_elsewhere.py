"""The shipped weights through `venibot segment` on frames unlike this project's.

An outside user's simulator writes what it likes: 480 x 640 colour PNGs, float frames in
decibels, 12-bit frames in uint16. Here a plain image model of its own (Rayleigh speckle
smoothed into grains, an anechoic ellipse, log compression to 50 dB) presents the same
frames those three ways; each must give the vein back at the input's size.
"""

import cv2
import numpy as np
import pytest

from app.cli import main

SHAPE = (480, 640)


def speckle_frames(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grey 0-255 float frames, masks, centroids x/y) of an image model that is not ours."""
    rng = np.random.default_rng(seed)
    h, w = SHAPE
    yy, xx = np.mgrid[:h, :w]
    frames, masks, centres = [], [], []
    for _ in range(n):
        grain = cv2.GaussianBlur(rng.rayleigh(1.0, SHAPE), (0, 0), sigmaX=3.0, sigmaY=1.5)
        cy, cx = rng.uniform(0.35, 0.65) * h, rng.uniform(0.3, 0.7) * w
        a, b = rng.uniform(0.08, 0.12) * w, rng.uniform(0.06, 0.09) * h
        vein = ((xx - cx) / a) ** 2 + ((yy - cy) / b) ** 2 < 1
        envelope = grain * np.where(vein, 0.08, 1.0)
        db = 20 * np.log10(envelope / envelope.max() + 1e-6)
        frames.append(np.clip((db + 50) / 50 * 255, 0, 255))
        masks.append(vein)
        centres.append((cx, cy))
    return np.array(frames), np.array(masks), np.array(centres)


def _write(kind: str, frames: np.ndarray, tmp_path):
    if kind == "colour-png-folder":
        folder = tmp_path / "png"
        folder.mkdir()
        for i, f in enumerate(frames):
            cv2.imwrite(str(folder / f"{i:03d}.png"), np.dstack([np.rint(f).astype(np.uint8)] * 3))
        return folder
    path = tmp_path / f"{kind}.npz"
    if kind == "float-decibels":
        np.savez(path, frames=(frames / 255 * 50 - 50).astype(np.float32))
    else:
        np.savez(path, frames=np.rint(frames / 255 * 4095).astype(np.uint16))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["colour-png-folder", "float-decibels", "uint16-12-bit"])
def test_shipped_weights_find_a_vein_of_another_image_model(kind, tmp_path):
    frames, masks, centres = speckle_frames(6, seed=4)
    out = tmp_path / "seg.npz"
    args = ["segment", "--source", str(_write(kind, frames, tmp_path)), "--output", str(out)]
    assert main([*args, "--backend", "torch-fp32", "--no-progress"]) == 0
    d = np.load(out)
    assert d["masks"].shape == (6, *SHAPE)
    error_px = np.hypot(*(d["centroids"] - centres).T)
    assert not np.isnan(error_px).any(), f"vein missed in frames {np.flatnonzero(np.isnan(error_px))}"
    assert error_px.max() < 3.0  # of 640 px; measured 0.95-0.97 px, DSC >= 0.87 (session 18)
    dice = [2 * (p & t).sum() / (p.sum() + t.sum()) for p, t in zip(d["masks"].astype(bool), masks, strict=True)]
    assert min(dice) > 0.8, (error_px, dice)

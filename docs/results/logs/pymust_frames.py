"""A few vein frames from pymust (a port of the MUST toolbox): an independent simulator.

Plane-wave compounding (7 tilts, -9 to +9 degrees) with a 48-element 0.3 mm-pitch linear
array at 7.5 MHz, delay-and-sum on the 70 x 70 grid of the project's frames (14.4 mm x
24 mm), envelope, a per-row depth gain, log compression to uint8 (40 dB). Tissue: random scatterers (30000, ~7 per
resolution cell) with a brighter skin layer and a fascia line; the vein is an ellipse
emptied of scatterers with a wall of brighter ones; the mask is that ellipse sampled at
the pixel centres. Slow on purpose-free CPUs (about a minute per frame), so few frames.

    .venv/bin/python docs/results/logs/pymust_frames.py OUT.npz N_FRAMES [SEED [TILTS]]

``pymust_frames.npz`` (6 frames): seed 11, 7 tilts. ``pymust_frames_s12.npz`` (session 13):
seed 12, 3 tilts (-9, 0, +9 degrees; less compounding, so grainier speckle, and ~2x faster).
"""

import sys
import time

import numpy as np
import pymust

ROWS, COLS = 70, 70
SCATTERERS = 30000
DYNAMIC_RANGE_DB = 40.0
WIDTH_MM, DEPTH_MM = 14.4, 24.0


def param() -> pymust.utils.Param:
    p = pymust.utils.Param()
    p.fc = 7.5e6
    p.pitch = 0.3e-3
    p.width = 0.27e-3
    p.Nelements = 48
    p.bandwidth = 70
    p.c = 1540.0
    p.fs = 4 * p.fc
    return p


def frame(rng: np.random.Generator, vein: tuple[float, float, float, float] | None, tilts: int = 7):
    n = SCATTERERS
    x = rng.uniform(-WIDTH_MM / 2, WIDTH_MM / 2, n)
    z = rng.uniform(0.3, DEPTH_MM, n)
    rc = rng.normal(size=n) * np.where(z < 1.2, 2.0, 1.0)
    rc = np.where(np.abs(z - rng.uniform(3.0, 5.0)) < 0.2, rc * 2.5, rc)
    mask = np.zeros((ROWS, COLS), np.uint8)
    if vein is not None:
        cx, cz, a, b = vein
        r = np.sqrt(((x - cx) / a) ** 2 + ((z - cz) / b) ** 2)
        keep = r >= 1.0
        rc = np.where((r >= 1.0) & (r < 1.0 + 0.25 / b), rc * 2.0, rc)
        x, z, rc = x[keep], z[keep], rc[keep]
        xc = (np.arange(COLS) + 0.5) * WIDTH_MM / COLS - WIDTH_MM / 2
        zc = (np.arange(ROWS) + 0.5) * DEPTH_MM / ROWS
        mask = ((((xc[None, :] - cx) / a) ** 2 + ((zc[:, None] - cz) / b) ** 2) < 1.0).astype(np.uint8)
    p = param()
    xi = ((np.arange(COLS) + 0.5) * WIDTH_MM / COLS - WIDTH_MM / 2) * 1e-3
    zi = ((np.arange(ROWS) + 0.5) * DEPTH_MM / ROWS) * 1e-3
    XI, ZI = np.meshgrid(xi, zi)
    bf = np.zeros(XI.shape, complex)
    for tilt_deg in np.linspace(-9.0, 9.0, tilts):
        dels = pymust.txdelay(p, np.deg2rad(tilt_deg))
        rf = pymust.simus(x * 1e-3, z * 1e-3, rc, dels, p)[0]
        iq = pymust.rf2iq(rf, p)
        m = pymust.dasmtx(1j * np.array(iq.shape), XI, ZI, dels, p)
        bf += (m @ iq.flatten(order="F")).reshape(XI.shape, order="F")
    env = np.abs(bf)
    env = env / np.median(env, axis=1, keepdims=True)  # depth gain: every row's median tissue level alike
    db = 20 * np.log10(env / np.percentile(env, 99.5) + 1e-6)
    img = np.clip((db + DYNAMIC_RANGE_DB) / DYNAMIC_RANGE_DB, 0, 1) * 255.0
    return np.rint(img).astype(np.uint8), mask


def main(out: str, n: str, seed: str = "11", tilts: str = "7") -> None:
    rng = np.random.default_rng(int(seed))
    frames, masks = [], []
    for i in range(int(n)):
        t = time.time()
        vein = None
        if i % 4 != 3:  # every fourth frame has no vein
            a, b = rng.uniform(1.2, 3.0), rng.uniform(0.6, 2.0)
            vein = (rng.uniform(-WIDTH_MM / 2 + a + 0.5, WIDTH_MM / 2 - a - 0.5), rng.uniform(4.0 + b, 14.0), a, b)
        f, m = frame(rng, vein, int(tilts))
        frames.append(f)
        masks.append(m)
        print(f"frame {i}: vein {vein}, {time.time() - t:.0f} s", flush=True)
        np.savez_compressed(out, frames=np.stack(frames), masks=np.stack(masks))  # nothing lost on a stop


if __name__ == "__main__":
    main(*sys.argv[1:5])

"""Validation probe of speckle-grain matching (session 16), before the rule was fixed.

Frames whose lateral lag-1 correlation on the network input is under T are blurred per
axis towards a reference (rho_x, rho_y) by the Gaussian-autocorrelation model of
``app/segmentation/grain.py``; pymust validation (s13+s14) and the three external phantom
families, through the engine (default weights). The first configuration, T = 0.5 with the
simulator's medians (0.91, 0.47), is the rule of grain_matching_rule.md; the printed lines
are in that file.

    .venv/bin/python docs/results/logs/grain_matching_probe.py
"""

import sys

import cv2
import numpy as np
import torch

from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice

sys.path.insert(0, "docs/results/logs")
import external_phantom_probe as E  # noqa: E402

CONFIGS = [("T.5 sim", 0.5, 0.91, 0.47), ("T.5 ph", 0.5, 0.80, 0.53), ("T.65 sim", 0.65, 0.91, 0.47),
           ("T.65 ph", 0.65, 0.80, 0.53)]  # fmt: skip


def rho(g: np.ndarray) -> tuple[float, float]:
    r = g.astype(np.float64) - cv2.GaussianBlur(g.astype(np.float64), (0, 0), 4)
    v = (r * r).mean()
    return ((r[:, 1:] * r[:, :-1]).mean() / v, (r[1:] * r[:-1]).mean() / v) if v > 0 else (1.0, 1.0)


def width_sq(p: float) -> float:
    return 0.0 if p <= 0 else (np.inf if p >= 1 else -1.0 / (4.0 * np.log(p)))


def sigma(p: float, ref: float) -> float:
    return float(np.sqrt(max(0.0, width_sq(ref) - width_sq(p))))


def ksize(s: float) -> int:
    return 2 * int(np.ceil(3 * s)) + 1 if s > 0 else 1


def matched(base, trigger: float, ref_x: float, ref_y: float, log: list):
    def resize(grey):
        batch = base(grey)
        g = batch[0, 0]
        px, py = rho(g)
        if px >= trigger:
            return batch
        sx, sy = sigma(px, ref_x), sigma(py, ref_y)
        log.append((px, py, sx, sy))
        if sx == 0 and sy == 0:
            return batch
        out = cv2.GaussianBlur(g, (ksize(sx), ksize(sy)), sigmaX=max(sx, 1e-3), sigmaY=max(sy, 1e-3))
        return np.ascontiguousarray(out[None, None], np.float32)

    return resize


def main() -> None:
    torch.set_num_threads(2)
    d = np.load("docs/results/logs/pymust_frames_val_s13_s14.npz")
    sets = {"pymust val": (d["frames"], d["masks"])}
    for name, (size, fam) in E.FAMILIES.items():
        rng = np.random.default_rng(7)
        pairs = [E.phantom(rng, size, fam) for _ in range(E.FRAMES_PER_FAMILY)]
        sets["ext " + name] = (np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]))
    seg = Segmenter(grain_matching=False)
    base = seg._resize_one
    for cname, trigger, ref_x, ref_y in [("none", 0.0, 0.0, 0.0), *CONFIGS]:
        log: list = []
        seg._resize_one = matched(base, trigger, ref_x, ref_y, log) if trigger > 0 else base
        line = [cname]
        for sname, (frames, masks) in sets.items():
            n0, found, fp, dd = len(log), 0, 0, []
            for f, m in zip(frames, masks, strict=True):
                r = seg.segment(f)
                if m.any():
                    found += r.mask.any()
                    dd.append(dice(r.mask, m))
                else:
                    fp += r.mask.any()
            nv = int(masks.reshape(len(masks), -1).any(1).sum())
            line.append(f"{sname}: {found}/{nv} FP {fp} DSC {np.mean(dd):.3f} trig {len(log) - n0}")
        print(" | ".join(line), flush=True)


if __name__ == "__main__":
    main()

import sys, numpy as np, cv2, torch
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice
torch.set_num_threads(2)
def rho(g):
    r = g.astype(np.float64) - cv2.GaussianBlur(g.astype(np.float64), (0, 0), 4)
    v = (r * r).mean()
    return ((r[:, 1:] * r[:, :-1]).mean() / v, (r[1:] * r[:-1]).mean() / v) if v > 0 else (1.0, 1.0)
def s2(p):
    return 0.0 if p <= 0 else (np.inf if p >= 1 else -1.0 / (4.0 * np.log(p)))
def sig(p, ref):
    return float(np.sqrt(max(0.0, s2(ref) - s2(p))))
def make(base, T, refx, refy, log):
    def f(grey):
        b = base(grey)
        g = b[0, 0]
        px, py = rho(g)
        if px >= T: return b
        sx, sy = sig(px, refx), sig(py, refy)
        log.append((px, py, sx, sy))
        k = lambda s: 2 * int(np.ceil(3 * s)) + 1 if s > 0 else 1
        out = cv2.GaussianBlur(g, (k(sx), k(sy)), sigmaX=max(sx, 1e-3), sigmaY=max(sy, 1e-3)) if (sx > 0 or sy > 0) else g
        return np.ascontiguousarray(out[None, None], np.float32)
    return f
sets = {}
d = np.load("docs/results/logs/pymust_frames_val_s13_s14.npz"); sets["pymust val"] = (d["frames"], d["masks"])
sys.path.insert(0, "docs/results/logs")
import external_phantom_probe as E
for name, (size, fam) in E.FAMILIES.items():
    rng = np.random.default_rng(7); pairs = [E.phantom(rng, size, fam) for _ in range(E.FRAMES_PER_FAMILY)]
    sets["ext " + name] = (np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]))
seg = Segmenter()
base = seg._resize_one
configs = [("T.5 ph", 0.5, 0.80, 0.53), ("T.65 sim", 0.65, 0.91, 0.47), ("T.65 ph", 0.65, 0.80, 0.53)]
for cname, T, rx, ry in configs:
    log = []
    seg._resize_one = make(base, T, rx, ry, log) if T > 0 else base
    line = [cname]
    for sname, (F, M) in sets.items():
        n0 = len(log)
        found = fp = 0; dd = []
        for f, m in zip(F, M):
            r = seg.segment(f)
            if m.any(): found += r.mask.any(); dd.append(dice(r.mask, m))
            else: fp += r.mask.any()
        nv = int(M.reshape(len(M), -1).any(1).sum())
        line.append(f"{sname}: {found}/{nv} FP {fp} DSC {np.mean(dd):.3f} trig {len(log)-n0}")
    print(" | ".join(line), flush=True)

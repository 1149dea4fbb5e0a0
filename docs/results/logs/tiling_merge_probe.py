import sys, numpy as np
import app.segmentation.tiling as T
import app.segmentation.inference as I
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice
d = np.load(sys.argv[1]); fr, ms = d["frames"], d["masks"]; sp = tuple(map(float, sys.argv[2].split(",")))
seg = Segmenter()
orig = T.merge
def nearest(plan, maps):
    H, W = plan.resampled_hw; yy, xx = np.mgrid[:H, :W]
    best = np.full((H, W), np.inf); out = np.zeros((H, W), np.float32)
    for (r, c), m in zip(plan.origins, maps):
        dist = np.maximum(np.abs(yy - (r + 34.5)) / 70, np.abs(xx - (c + 34.5)) / 70)
        inside = (yy >= r) & (yy < r + 70) & (xx >= c) & (xx < c + 70)
        take = inside & (dist < best)
        full = np.zeros((H, W), np.float32); full[r:r+70, c:c+70] = m
        out[take] = full[take]; best[take] = dist[take]
    return out
variants = [(n, fn, e) for n, fn, e in (("tent0.1", orig, 0.1), ("tent0.01", orig, 0.01), ("tent0.001", orig, 0.001), ("nearest", nearest, 0.1)) if n in sys.argv[3].split(",")]
for name, fn, edge in variants:
    T.EDGE_WEIGHT = edge; I.merge = fn
    ds, miss, fp, nv, nf = [], 0, 0, 0, 0
    for f, m in zip(fr, ms):
        r = seg.segment(f, pixel_spacing_mm=sp)
        if m.any():
            nv += 1; ds.append(dice(r.mask, m)); miss += r.centroid_px is None
        else:
            nf += 1; fp += r.centroid_px is not None
    print(sys.argv[1].split("/")[-1], name, "DSC %.3f misses %d/%d FP %d/%d" % (np.mean(ds), miss, nv, fp, nf), flush=True)

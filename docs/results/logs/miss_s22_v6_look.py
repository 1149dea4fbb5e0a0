"""Two of s22 volunteer 6's missed frames at 6x: frame, true mask outline, round 18's probability.

.venv/bin/python docs/results/logs/miss_s22_v6_look.py   # -> miss_s22_v6_round18.png (session 27)
"""

import cv2
import numpy as np

from app.imaging.dataset import load_dataset
from app.segmentation.inference import Segmenter

SIDE_PX = 420


def tile(image: np.ndarray) -> np.ndarray:
    return cv2.resize(image, (SIDE_PX, SIDE_PX), interpolation=cv2.INTER_NEAREST)


seg = Segmenter("resources/models/venibot_semi_resnext_unet.safetensors")
ds = load_dataset("data/sim_test_s22.npz")
picked = np.where((ds.volunteer == 6) & ds.masks.reshape(len(ds), -1).any(1))[0][::6][:4]
rows = []
for i in picked:
    r = seg.segment(ds.frames[i])
    inside = float(r.probability[ds.masks[i] > 0].max())
    print(i, f"peak probability in the true mask {inside:.3f}, anywhere {float(r.probability.max()):.3f}")
    frame = tile(cv2.cvtColor(ds.frames[i], cv2.COLOR_GRAY2BGR))
    outline = frame.copy()
    contours, _ = cv2.findContours(tile(ds.masks[i]), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(outline, contours, -1, (0, 0, 255), 1)
    prob = tile(cv2.applyColorMap(np.clip(r.probability * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_JET))
    rows.append(np.hstack([frame, outline, prob]))
cv2.imwrite("docs/results/logs/miss_s22_v6_round18.png", np.vstack(rows[:2]))

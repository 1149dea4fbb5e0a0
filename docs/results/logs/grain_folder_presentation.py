"""pymust s12 test frames as 160 x 140 colour PNGs in an images/ + masks/ folder, through
`venibot segment` with and without speckle-grain matching (session 16).

    .venv/bin/python docs/results/logs/grain_folder_presentation.py OUT.json
"""

import glob
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from app.cli import main as cli
from app.segmentation.metrics import dice


def main(out: str) -> None:
    d = np.load("docs/results/logs/pymust_frames_s12.npz")
    report = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "images").mkdir()
        (root / "masks").mkdir()
        for i, (f, m) in enumerate(zip(d["frames"], d["masks"], strict=True)):
            big = cv2.resize(f, (160, 140), interpolation=cv2.INTER_LINEAR)
            cv2.imwrite(str(root / "images" / f"{i:03d}.png"), cv2.cvtColor(big, cv2.COLOR_GRAY2BGR))
            cv2.imwrite(
                str(root / "masks" / f"{i:03d}.png"), cv2.resize(m * 255, (160, 140), interpolation=cv2.INTER_NEAREST)
            )
        masks = [cv2.imread(p, 0) > 0 for p in sorted(glob.glob(str(root / "masks" / "*.png")))]
        for flag in ([], ["--no-grain-matching"]):
            seg = root / "seg.npz"
            assert cli(["segment", "--source", str(root), "--output", str(seg), *flag]) == 0
            r = np.load(seg)
            vein = [i for i, m in enumerate(masks) if m.any()]
            row = {
                "veins_found": int(sum(r["masks"][i].any() for i in vein)), "vein_frames": len(vein),
                "dice": float(np.mean([dice(r["masks"][i], masks[i].astype(np.uint8)) for i in vein])),
                "false_masks": int(sum(r["masks"][i].any() for i, m in enumerate(masks) if not m.any())),
                "accepted_vein_dice": [round(dice(r["masks"][i], masks[i].astype(np.uint8)), 3) for i in vein if r["accepted"][i]],
            }  # fmt: skip
            report["grain_matching_off" if flag else "grain_matching_on"] = row
            print(flag or "default", row, flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])

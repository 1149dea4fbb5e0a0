"""The default-file CI guards of ``tests/segmentation/test_weights_shipped.py`` on other files (session 24).

    .venv/bin/python docs/results/logs/ci_guards_round22.py OUT.json NAME=WEIGHTS ...

The same frames and counts as the two tests (filled-lumen phantoms at -10 ... -5 dB: veins
found and masks with DSC > 0.5 of 24, the guard >= 13 and >= 6; pymust frames without grain
matching: masks with DSC > 0.6 of 5, the guard >= 4), torch-fp32, each file's own view.
"""

import json
import sys
from pathlib import Path

import numpy as np

from app.imaging.phantom import render_phantom_with_fill
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice


def main(out: str, *specs: str) -> None:
    rng, frames = np.random.default_rng(515), []
    while len(frames) < 24:
        image, mask, fill = render_phantom_with_fill(rng, lumen_fill=1.0)
        if fill is not None and 10**-1.0 <= fill < 10**-0.5:
            frames.append((image, mask))
    d = np.load(Path("tests/segmentation/pymust_frames.npz"))
    report = {}
    for spec in specs:
        name, path = spec.split("=", 1)
        seg = Segmenter(path, backend="torch-fp32")
        filled = [float(dice(seg.segment(i).mask, m)) for i, m in frames]
        plain = Segmenter(path, backend="torch-fp32", grain_matching=False)
        pym = [float(dice(plain.segment(f).mask, m)) for f, m in zip(d["frames"], d["masks"], strict=True) if m.any()]
        report[name] = {"filled_found": sum(x > 0 for x in filled), "filled_dsc_over_0_5": sum(x > 0.5 for x in filled),
                        "pymust_plain_dsc_over_0_6": sum(x > 0.6 for x in pym), "field_of_view": seg.field_of_view}  # fmt: skip
        print(name, report[name], flush=True)
    Path(out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:])

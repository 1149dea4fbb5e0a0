"""The shipped default weights: they load, hold both mean-teacher roles, and give the golden output.

Regenerate the golden file only when the shipped weights are retrained::

    .venv/bin/python tests/segmentation/test_weights_shipped.py --write
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from app.segmentation import augment as aug
from app.segmentation.model import vein_probability
from app.segmentation.weights import DEFAULT_WEIGHTS, SIMULATOR_WEIGHTS, load_model, read_weights

GOLDEN = Path(__file__).with_name("test_weights_shipped_golden.json")
#: Max allowed difference of the pooled vein probabilities (float32 CPU kernels differ slightly).
TOLERANCE = 2e-3


def probe_frames() -> np.ndarray:
    """Four fixed 70×70 frames: dark ellipses of several sizes on speckle."""
    rng = np.random.default_rng(1234)
    yy, xx = np.mgrid[:70, :70]
    out = np.zeros((4, 70, 70), np.uint8)
    for i, (cx, cy, r) in enumerate([(35, 30, 6), (20, 45, 4), (50, 25, 9), (35, 35, 0)]):
        img = rng.normal(110, 25, (70, 70))
        if r:
            img[((xx - cx) / r) ** 2 + ((yy - cy) / (0.7 * r)) ** 2 < 1] = 15
        out[i] = np.clip(img, 0, 255)
    return out


def pooled_probabilities(role: str | None = None) -> np.ndarray:
    model = load_model(DEFAULT_WEIGHTS, role=role)
    view = read_weights(DEFAULT_WEIGHTS)[1].info.get("field_of_view", "full")
    with torch.no_grad():
        p = vein_probability(model(aug.resize_frames(probe_frames(), view=view)))
    return torch.nn.functional.avg_pool2d(p.unsqueeze(1), 8)[:, 0].numpy().astype(np.float64)


def test_shipped_weights_load_with_both_roles():
    states, info = read_weights(DEFAULT_WEIGHTS)
    assert set(info.roles) == {"teacher", "student"}
    assert info.primary in info.roles
    assert info.info.get("method") == "mean_teacher"
    assert DEFAULT_WEIGHTS.stat().st_size < 25 * 1024 * 1024


def test_the_opt_in_simulator_weights_load_and_find_a_dark_ellipse():
    path = SIMULATOR_WEIGHTS
    _, info = read_weights(path)
    assert set(info.roles) == {"teacher", "student"} and info.info.get("method") == "mean_teacher"
    model = load_model(path)
    with torch.no_grad():
        p = vein_probability(model(aug.resize_frames(probe_frames())))[0].numpy()
    row, col = np.unravel_index(int(np.argmax(p)), p.shape)
    x, y = (col + 0.5) * 70 / 64 - 0.5, (row + 0.5) * 70 / 64 - 0.5
    assert p.max() > 0.5 and ((x - 35) / 6) ** 2 + ((y - 30) / 4.2) ** 2 < 1  # the first probe ellipse


def test_shipped_weights_golden_output():
    golden = json.loads(GOLDEN.read_text())
    for role, expected in golden.items():
        got = pooled_probabilities(role)
        diff = float(np.abs(got - np.asarray(expected)).max())
        assert diff <= TOLERANCE, f"role {role}: pooled probabilities differ from golden by max {diff:.2e}"


if __name__ == "__main__" and "--write" in sys.argv:
    _, info = read_weights(DEFAULT_WEIGHTS)
    GOLDEN.write_text(json.dumps({r: pooled_probabilities(r).round(6).tolist() for r in info.roles}))
    print(f"wrote {GOLDEN}")


def test_shipped_names_resolve_and_a_real_file_of_that_name_wins(tmp_path, monkeypatch):
    from app.segmentation.inference import Segmenter
    from app.segmentation.weights import resolve_weights

    assert resolve_weights(None) == resolve_weights("default") == DEFAULT_WEIGHTS
    assert resolve_weights("simulator") == SIMULATOR_WEIGHTS and SIMULATOR_WEIGHTS.is_file()
    assert Segmenter("simulator", backend="torch-fp32").weights_path == str(SIMULATOR_WEIGHTS)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "simulator").write_bytes(b"not weights")
    assert resolve_weights("simulator") == Path("simulator")
    assert resolve_weights("elsewhere.safetensors") == Path("elsewhere.safetensors")


def test_the_default_weights_find_filled_lumens():
    """Phantoms whose lumen is filled to 10-5 dB under the tissue around it (the filled-lumen
    family of the training data, an unused seed). Measured (torch-fp32, session 22): the
    default (round 18) finds 16 of these 24, 9 with DSC > 0.5; round 17 found 9 (5)."""
    from app.imaging.phantom import render_phantom_with_fill
    from app.segmentation.inference import Segmenter
    from app.segmentation.metrics import dice

    rng, frames = np.random.default_rng(515), []
    while len(frames) < 24:
        image, mask, fill = render_phantom_with_fill(rng, lumen_fill=1.0)
        if fill is not None and 10**-1.0 <= fill < 10**-0.5:  # -10 ... -5 dB
            frames.append((image, mask))
    seg = Segmenter(DEFAULT_WEIGHTS, backend="torch-fp32")
    scores = [float(dice(seg.segment(image).mask, mask)) for image, mask in frames]
    assert sum(d > 0 for d in scores) >= 13 and sum(d > 0.5 for d in scores) >= 6, scores


def test_the_default_weights_find_veins_of_an_independent_simulator():
    """Six pymust frames (plane-wave compounding, docs/results/logs/pymust_frames.py): five
    with a vein, one without. The simulator-only file finds none of the five."""
    from app.segmentation.inference import Segmenter
    from app.segmentation.metrics import dice

    d = np.load(Path(__file__).with_name("pymust_frames.npz"))
    scores = {}
    for matching in (False, True):
        seg = Segmenter(DEFAULT_WEIGHTS, backend="torch-fp32", grain_matching=matching)
        found = []
        for frame, mask in zip(d["frames"], d["masks"], strict=True):
            result = seg.segment(frame)
            if mask.any():
                found.append(dice(result.mask, mask))
            else:
                assert not result.mask.any()
        assert len(found) == 5
        scores[matching] = sorted(found)
    # Without grain matching four of the five are found (the fifth, a 2.9 x 2.6 mm lumen at
    # 5.5 mm, is barely darker than the tissue: grey 151 against 179), with masks that
    # overlap the truth well; smoothed to the simulator's grain (the default) all five.
    plain, matched = scores[False], scores[True]
    assert sum(s > 0.6 for s in plain) >= 4 and np.mean(plain[1:]) > 0.8
    assert all(s > 0.3 for s in matched) and np.mean(matched) > 0.8 and np.mean(matched) > np.mean(plain)

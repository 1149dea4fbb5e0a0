"""Generic vein phantoms: determinism, labels on dark lumens only, the dataset layout, the CLI."""

import cv2
import numpy as np
import pytest

from app.imaging.dataset import CONDITION_UNKNOWN, load_dataset
from app.imaging.phantom import VEIN_FREE_FRACTION, phantom_dataset, render_phantom


def test_the_same_seed_gives_the_same_frames_and_masks():
    a = [render_phantom(np.random.default_rng(4)) for _ in range(3)]
    b = [render_phantom(np.random.default_rng(4)) for _ in range(3)]
    for (fa, ma), (fb, mb) in zip(a, b, strict=True):
        assert np.array_equal(fa, fb) and np.array_equal(ma, mb)
        assert fa.shape == ma.shape == (70, 70) and fa.dtype == ma.dtype == np.uint8
        assert set(np.unique(ma)) <= {0, 1}


def test_every_label_lies_on_a_lumen_darker_than_its_surroundings():
    rng = np.random.default_rng(0)
    pairs = [render_phantom(rng) for _ in range(300)]
    vein = np.array([m.any() for _, m in pairs])
    assert abs((~vein).mean() - VEIN_FREE_FRACTION) < 0.07
    for f, m in (p for p, v in zip(pairs, vein, strict=True) if v):
        ring = (cv2.dilate(m, np.ones((7, 7), np.uint8)) > 0) & (m == 0)
        assert f[m > 0].mean() < f[ring].mean() - 5.0
        rows = np.nonzero(m.any(1))[0]
        assert rows.size >= 1 and m.sum() >= 3  # drawn veins are never below what a label can show


def test_frames_vary_in_speckle_size_and_brightness():
    rng = np.random.default_rng(1)
    frames = [render_phantom(rng)[0].astype(np.float32) for _ in range(60)]
    means = [f.mean() for f in frames]
    # Speckle grain: correlation of neighbouring columns.
    grain = [np.corrcoef(f[:, :-1].ravel(), f[:, 1:].ravel())[0, 1] for f in frames]
    assert np.ptp(means) > 40 and np.ptp(grain) > 0.3


def test_phantom_dataset_writes_a_labeled_dataset(tmp_path):
    path = phantom_dataset(tmp_path / "ph.npz", frames=35, seed=2, group=10, progress=False)
    ds = load_dataset(path)
    assert len(ds) == 35 and ds.labeled.all()
    assert list(np.bincount(ds.volunteer)) == [10, 10, 10, 5]
    assert (ds.condition == CONDITION_UNKNOWN).all()
    rng = np.random.default_rng(2)
    first, mask = render_phantom(rng)
    assert np.array_equal(ds.frames[0], first) and np.array_equal(ds.masks[0], mask)
    with_vein = ds.masks.reshape(35, -1).any(1)
    assert np.isnan(ds.centroid_px[~with_vein]).all() and np.isfinite(ds.centroid_px[with_vein]).all()
    with pytest.raises(ValueError):
        phantom_dataset(tmp_path / "none.npz", frames=0, progress=False)


def test_cli_dataset_phantom(tmp_path, capsys):
    from app.cli import main as cli_main

    out = tmp_path / "p.npz"
    assert cli_main(["dataset", "phantom", "--out", str(out), "--frames", "6", "--seed", "1", "--no-progress"]) in (
        0,
        None,
    )
    assert "6 labeled phantom frames" in capsys.readouterr().out
    assert len(load_dataset(out)) == 6


def _lumen_contrast(pairs) -> list[float]:
    out = []
    for f, m in pairs:
        if m.any():
            ring = (cv2.dilate(m, np.ones((7, 7), np.uint8)) > 0) & (m == 0)
            out.append(float(f[ring].mean() - f[m > 0].mean()))
    return out


def test_filled_lumens_are_darker_than_tissue_but_less_than_anechoic_ones():
    anechoic = _lumen_contrast([render_phantom(np.random.default_rng([5, i])) for i in range(150)])
    filled = _lumen_contrast([render_phantom(np.random.default_rng([5, i]), lumen_fill=1.0) for i in range(150)])
    assert len(filled) == len(anechoic) > 100  # the fill changes the lumen, not whether a vein is drawn
    assert np.median(filled) > 3.0  # still a darker lumen
    assert np.median(filled) < 0.8 * np.median(anechoic)
    with pytest.raises(ValueError, match="lumen_fill"):
        phantom_dataset("unused.npz", frames=3, lumen_fill=1.5, progress=False)


def test_cli_dataset_phantom_lumen_fill(tmp_path, capsys):
    from app.cli import main as cli_main

    out = tmp_path / "f.npz"
    args = ["dataset", "phantom", "--out", str(out), "--frames", "4", "--seed", "3", "--no-progress"]
    assert cli_main([*args, "--lumen-fill", "1"]) == 0
    ds = load_dataset(out)
    assert np.array_equal(ds.frames[0], render_phantom(np.random.default_rng(3), 1.0)[0])
    assert cli_main([*args, "--lumen-fill", "1.5"]) != 0
    assert "--lumen-fill" in capsys.readouterr().err

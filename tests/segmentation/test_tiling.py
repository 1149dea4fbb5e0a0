"""Frames of a wider or deeper field than the network's, segmented at the trained scale in windows."""

import numpy as np
import pytest

from app.errors import SegmentationError, SourceError
from app.segmentation.tiling import MAX_TILES, TRAINED_FIELD_MM, TRAINED_GRID_PX, merge, plan_tiles

TRAINED_SPACING = (TRAINED_FIELD_MM[0] / TRAINED_GRID_PX[0], TRAINED_FIELD_MM[1] / TRAINED_GRID_PX[1])


@pytest.mark.parametrize("shape", [(70, 70), (256, 256), (80, 48), (140, 100)])
def test_a_frame_of_the_trained_field_on_any_grid_keeps_the_one_window_path(shape):
    spacing = (TRAINED_FIELD_MM[0] / shape[0], TRAINED_FIELD_MM[1] / shape[1])
    assert plan_tiles(shape, spacing) is None
    assert plan_tiles(shape, (spacing[0] * 1.2, spacing[1] / 1.2)) is None  # within a quarter


def test_a_wide_deep_frame_is_covered_by_overlapping_windows_at_the_trained_scale():
    plan = plan_tiles((128, 96), (40.0 / 128, 28.8 / 96))  # 40 mm deep, 28.8 mm wide
    assert plan.field_mm == pytest.approx((40.0, 28.8))
    assert plan.resampled_hw == (117, 140) and plan.window_hw == TRAINED_GRID_PX
    rows, cols = sorted({r for r, _ in plan.origins}), sorted({c for _, c in plan.origins})
    assert rows == [0, 24, 47] and cols == [0, 35, 70] and plan.tiles == 9
    covered = np.zeros(plan.resampled_hw, bool)
    for r, c in plan.origins:
        covered[r : r + 70, c : c + 70] = True
    assert covered.all()
    assert max(np.diff(rows).max(), np.diff(cols).max()) <= 35  # at least half a window of overlap
    assert "3 x 3 overlapping windows" in plan.describe()
    narrow = plan_tiles((117, 30), (40.0 / 117, 6.0 / 30))  # deeper, but narrower than one window
    assert narrow.resampled_hw == (117, 29) and narrow.canvas_hw == (117, 70) and narrow.tiles == 3
    assert narrow.padded and narrow.left_px == 20
    shallow = plan_tiles((41, 70), (14.0 / 41, 14.4 / 70))  # a smaller field: one window, padded below
    assert shallow.resampled_hw == (41, 70) and shallow.canvas_hw == (70, 70) and shallow.tiles == 1
    assert "one window (the smaller side padded" in shallow.describe()
    canvas = np.arange(70 * 70, dtype=np.float32).reshape(70, 70)
    np.testing.assert_array_equal(shallow.crop(canvas), canvas[:41])


def test_merge_takes_each_pixel_from_the_window_whose_centre_is_nearest():
    from app.segmentation.tiling import owners

    plan = plan_tiles((128, 96), (40.0 / 128, 28.8 / 96))
    owner = owners(plan)
    for k, (r, c) in enumerate(plan.origins):  # a window owns only pixels it covers, its centre among them
        rows, cols = np.nonzero(owner == k)
        assert rows.min() >= r and rows.max() < r + 70 and cols.min() >= c and cols.max() < c + 70
        assert owner[r + 35, c + 35] == k
    flat = merge(plan, [np.full((70, 70), 0.7, np.float32)] * plan.tiles)
    np.testing.assert_allclose(flat, 0.7)
    marked = merge(plan, [np.full((70, 70), float(k), np.float32) for k in range(plan.tiles)])
    np.testing.assert_array_equal(marked, owner.astype(np.float32))
    with pytest.raises(SegmentationError):
        merge(plan, [flat[:70, :70]] * 2)


@pytest.mark.parametrize("bad", [0, -0.3, float("nan"), "x", (0.3, 0.3, 0.3), (0.3, 0.0)])
def test_bad_spacings_are_segmentation_errors(bad):
    with pytest.raises(SegmentationError, match="pixel spacing"):
        plan_tiles((100, 100), bad)


def test_a_spacing_that_would_need_too_many_windows_is_refused():
    with pytest.raises(SegmentationError, match=f"at most {MAX_TILES}"):
        plan_tiles((640, 480), 1.0)  # a PLUS placeholder spacing: a 64 cm frame


def _disk(shape, centre_xy, radius):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    image = np.full(shape, 200, np.uint8)
    image[(xx - centre_xy[0]) ** 2 + (yy - centre_xy[1]) ** 2 <= radius**2] = 10
    return image


@pytest.fixture(scope="module")
def oracle_segmenter(tmp_path_factory):
    """The engine around a network whose probability is the frame's darkness (exact checks)."""
    import torch

    from app.segmentation.inference import Segmenter
    from app.segmentation.model import build_model
    from app.segmentation.weights import save_weights

    torch.manual_seed(0)
    path = save_weights(tmp_path_factory.mktemp("w") / "w.safetensors", build_model().eval())
    seg = Segmenter(path, backend="torch-fp32")
    seg._runner = lambda batch: (1.0 - batch[:, 0]).astype(np.float32)
    return seg


def test_a_small_vein_in_a_wide_frame_is_found_in_its_window_at_input_size(oracle_segmenter):
    shape, spacing = (128, 96), (40.0 / 128, 28.8 / 96)
    centre = (70.3, 96.6)  # lower right, 2.5 mm across in a 40 x 28.8 mm field
    image = _disk(shape, centre, 4.2)
    calls = []
    runner = oracle_segmenter._runner
    oracle_segmenter._runner = lambda batch: calls.append(batch.shape) or runner(batch)
    try:
        res = oracle_segmenter.segment(image, pixel_spacing_mm=spacing)
    finally:
        oracle_segmenter._runner = runner
    assert len(calls) == 9 and all(c == (1, 1, 64, 64) for c in calls)
    assert res.mask.shape == shape and res.probability.shape == shape
    assert any("overlapping windows" in n for n in res.notes)
    assert res.centroid_px == pytest.approx(centre, abs=0.6)
    truth = (image < 100).astype(np.uint8)
    assert (res.mask & truth).sum() / truth.sum() > 0.8 and (res.mask & ~truth.astype(bool)).sum() < 0.3 * truth.sum()
    whole = oracle_segmenter.segment(image)  # without a spacing: one window, as before
    assert not any("overlapping windows" in n for n in whole.notes)


def test_a_vein_in_a_shallow_frame_is_found_in_a_padded_window(oracle_segmenter):
    shape, spacing = (41, 70), (14.0 / 41, 14.4 / 70)  # 14 mm deep: seen whole it would be stretched
    centre = (40.2, 20.5)
    image = _disk(shape, centre, 4.0)
    res = oracle_segmenter.segment(image, pixel_spacing_mm=spacing)
    assert res.mask.shape == shape and any("padded" in n for n in res.notes)
    assert res.centroid_px == pytest.approx(centre, abs=0.5)
    truth = (image < 100).astype(np.uint8)
    assert (res.mask & truth).sum() / truth.sum() > 0.8 and res.mask.sum() < 1.3 * truth.sum()


def test_segment_stream_takes_the_spacing_from_the_frames_and_scales_it_to_the_70_px_frame(oracle_segmenter, tmp_path):
    from app.imaging.sources import open_source

    shape = (128, 96)  # 40 x 28.8 mm at 0.3125 x 0.3 mm
    np.savez(tmp_path / "wide.npz", frames=np.stack([_disk(shape, (30.0, 40.0), 4.0)] * 2))
    for native in (True, False):
        with open_source(f"{tmp_path / 'wide.npz'}?pixel_spacing_mm=0.3125,0.3", fps=0) as src:
            results = [r for _, r in oracle_segmenter.segment_stream(src, native=native)]
        assert len(results) == 2
        assert all(any("3 x 3 overlapping windows" in n for n in r.notes) for r in results), native
        expect = (30.0, 40.0) if native else ((30.0 + 0.5) * 70 / 96 - 0.5, (40.0 + 0.5) * 70 / 128 - 0.5)
        assert results[0].centroid_px == pytest.approx(expect, abs=0.8), native
    with open_source(tmp_path / "wide.npz", fps=0) as src:  # no spacing: one window
        assert not any("windows" in n for _, r in oracle_segmenter.segment_stream(src, native=True) for n in r.notes)
    with open_source(f"{tmp_path / 'wide.npz'}?pixel_spacing_mm=1", fps=0) as src:  # 128 mm: refused, seen whole
        results = [r for _, r in oracle_segmenter.segment_stream(src, native=True)]
    assert len(results) == 2 and not any("windows" in n for r in results for n in r.notes)


@pytest.mark.parametrize("text, expect", [("0.3", (0.3, 0.3)), ("0.34,0.2", (0.34, 0.2)), ("0.34x0.2", (0.34, 0.2))])
def test_the_pixel_spacing_option_of_file_sources(tmp_path, text, expect):
    from app.imaging.sources import open_source

    np.savez(tmp_path / "a.npz", frames=np.zeros((1, 90, 60), np.uint8))
    with open_source(f"{tmp_path / 'a.npz'}?pixel_spacing_mm={text}", fps=0) as src:
        assert next(iter(src)).meta["pixel_spacing_mm"] == pytest.approx(expect)
    for bad in ("0", "a", "0.3,0.2,0.1", "-1"):
        with pytest.raises(SourceError, match="pixel_spacing_mm"):
            open_source(f"{tmp_path / 'a.npz'}?pixel_spacing_mm={bad}", fps=0)


def test_metaimage_and_nrrd_headers_give_the_spacing_and_a_placeholder_1_is_none(tmp_path):
    import metaimageio
    import nrrd

    from app.imaging.sources import open_source

    frames = np.zeros((2, 90, 60), np.uint8)
    metaimageio.write(tmp_path / "a.mha", frames, ElementSpacing=(0.2, 0.3, 1.0))  # the header's x y z order
    metaimageio.write(tmp_path / "b.mha", frames)  # ElementSpacing 1 1 1
    nrrd.write(str(tmp_path / "c.nrrd"), frames.transpose(2, 1, 0), {"spacings": [0.2, 0.3, 1.0]})
    got = {}
    for name in ("a.mha", "b.mha", "c.nrrd"):
        with open_source(tmp_path / name, fps=0) as src:
            got[name] = next(iter(src)).meta.get("pixel_spacing_mm")
    assert got["a.mha"] == pytest.approx((0.3, 0.2)) and got["c.nrrd"] == pytest.approx((0.3, 0.2))
    assert got["b.mha"] is None


@pytest.mark.slow
def test_the_shipped_weights_find_veins_of_a_deeper_field_in_windows():
    """Frames of this simulator on a 40 mm deep view (the trained one is 24 mm): seen whole, the
    vein is shrunk below what the network learned; at the trained scale it is found again."""
    from app.imaging.dataset import session_states
    from app.imaging.simulator import ForearmSimulator, ProbeGeometry, Volunteer
    from app.segmentation.inference import Segmenter
    from app.segmentation.metrics import dice

    deep = ProbeGeometry(rows=117, cols=70, depth_mm=40.0)
    frames, masks = [], []
    for v in range(4):
        vol = Volunteer.sample(61, v)
        ref, sim = ForearmSimulator(vol, ProbeGeometry()), ForearmSimulator(vol, deep)
        for state, _ in session_states(ref, 10, 61):
            f = sim.render(state)
            if f.mask.any():
                frames.append(f.image)
                masks.append(f.mask)
    seg = Segmenter(backend="torch-fp32")
    spacing = (deep.dz_mm, deep.dx_mm)
    whole = [dice(seg.segment(f).mask, m) for f, m in zip(frames, masks, strict=True)]
    tiled = [dice(seg.segment(f, pixel_spacing_mm=spacing).mask, m) for f, m in zip(frames, masks, strict=True)]
    found_whole, found_tiled = sum(d > 0 for d in whole), sum(d > 0 for d in tiled)
    assert len(frames) >= 20
    assert found_tiled >= 0.8 * len(frames) and found_tiled >= found_whole + 0.25 * len(frames)
    assert np.mean(tiled) > np.mean(whole) + 0.25


def test_venibot_segment_takes_the_spacing_for_any_source(tmp_path, caplog, capsys):
    import torch

    from app.cli import EXIT_ERROR, main
    from app.segmentation.model import build_model
    from app.segmentation.weights import save_weights

    torch.manual_seed(0)
    weights = save_weights(tmp_path / "w.safetensors", build_model().eval())
    np.savez(tmp_path / "wide.npz", frames=np.stack([_disk((128, 96), (30.0, 40.0), 4.0)] * 2))
    base = ["segment", "--source", str(tmp_path / "wide.npz"), "--weights", str(weights), "--backend", "torch-fp32"]
    with caplog.at_level("WARNING"):
        assert main([*base, "--output", str(tmp_path / "o.npz"), "--pixel-spacing-mm", "0.3125,0.3"]) == 0
    assert "3 x 3 overlapping windows" in caplog.text
    assert np.load(tmp_path / "o.npz")["masks"].shape == (2, 128, 96)
    caplog.clear()
    with caplog.at_level("WARNING"):
        assert main([*base, "--output", str(tmp_path / "p.npz")]) == 0
    assert "windows" not in caplog.text  # no spacing: seen whole
    assert main([*base, "--output", str(tmp_path / "q.npz"), "--pixel-spacing-mm", "0"]) == EXIT_ERROR
    assert "--pixel-spacing-mm" in capsys.readouterr().err and not (tmp_path / "q.npz").exists()


def test_venibot_segment_suggests_the_spacing_when_few_veins_are_found_and_none_was_known(tmp_path, capsys):
    import torch

    from app.cli import main
    from app.cli.segment import FIELD_HINT_FRAMES
    from app.segmentation.model import build_model
    from app.segmentation.weights import save_weights

    torch.manual_seed(0)
    weights = save_weights(tmp_path / "w.safetensors", build_model().eval())
    np.savez(tmp_path / "blank.npz", frames=np.full((FIELD_HINT_FRAMES, 90, 60), 120, np.uint8))  # nothing found
    base = ["segment", "--source", str(tmp_path / "blank.npz"), "--weights", str(weights), "--backend", "torch-fp32"]
    assert main([*base, "--output", str(tmp_path / "o.npz")]) == 0
    assert f"found in only 0 of {FIELD_HINT_FRAMES} frames" in capsys.readouterr().err
    assert main([*base, "--output", str(tmp_path / "p.npz"), "--pixel-spacing-mm", "0.27,0.24"]) == 0
    assert "--pixel-spacing-mm R[,C] so that" not in capsys.readouterr().err  # the field was known: no hint


def test_the_trained_field_is_the_simulated_probe_s_view():
    from app.imaging.simulator import ProbeGeometry

    probe = ProbeGeometry()
    assert (probe.depth_mm, probe.width_mm) == TRAINED_FIELD_MM
    assert (probe.rows, probe.cols) == TRAINED_GRID_PX


def test_spacing_disagreement_is_beyond_the_tiling_factor_on_either_axis():
    from app.imaging.sources import spacing_disagreement

    assert spacing_disagreement((0.3, 0.2), (0.3, 0.2)) is None
    assert spacing_disagreement((0.36, 0.2), (0.3, 0.2)) is None  # 1.2x: within the factor
    assert "0.3 x 0.2 mm" in spacing_disagreement((0.3, 0.5), (0.3, 0.2))
    assert spacing_disagreement(0.3, (0.3, 0.2)) is not None  # 0.3 square against 0.2 wide
    assert spacing_disagreement(None, (0.3, 0.2)) is None and spacing_disagreement(0.3, "junk") is None


def test_a_spacing_option_that_contradicts_the_files_own_is_used_said_and_the_files_kept(tmp_path, caplog):
    import metaimageio

    from app.imaging.sources import open_source

    metaimageio.write(tmp_path / "a.mha", np.zeros((2, 90, 60), np.uint8), ElementSpacing=(0.2, 0.3, 1.0))
    with caplog.at_level("WARNING"), open_source(f"{tmp_path / 'a.mha'}?pixel_spacing_mm=0.6", fps=0) as src:
        metas = [f.meta for f in src]
    assert len(metas) == 2 and all(m["pixel_spacing_mm"] == pytest.approx((0.6, 0.6)) for m in metas)
    assert all(m["file_pixel_spacing_mm"] == pytest.approx((0.3, 0.2)) for m in metas)
    said = [r.getMessage() for r in caplog.records if "was given" in r.getMessage()]
    assert len(said) == 1 and "the source says 0.3 x 0.2 mm" in said[0]  # once, not per frame
    caplog.clear()
    with caplog.at_level("WARNING"), open_source(f"{tmp_path / 'a.mha'}?pixel_spacing_mm=0.32,0.2", fps=0) as src:
        assert len(list(src)) == 2
    assert not any("was given" in r.getMessage() for r in caplog.records)  # agrees: nothing to say


def test_segment_stream_says_when_the_given_spacing_contradicts_the_frames(oracle_segmenter, tmp_path, caplog):
    import metaimageio

    from app.imaging.sources import open_source

    frames = np.stack([_disk((128, 96), (30.0, 40.0), 4.0)] * 2)
    metaimageio.write(tmp_path / "w.mha", frames, ElementSpacing=(0.3, 0.3125, 1.0))
    for given, warned in (((0.3125, 0.3), False), ((0.19, 0.15), True)):
        caplog.clear()
        oracle_segmenter._notes_logged.clear()
        with caplog.at_level("WARNING"), open_source(tmp_path / "w.mha", fps=0) as src:
            results = [r for _, r in oracle_segmenter.segment_stream(src, native=True, pixel_spacing_mm=given)]
        assert len(results) == 2
        assert any("was given" in r.getMessage() for r in caplog.records) is warned, given

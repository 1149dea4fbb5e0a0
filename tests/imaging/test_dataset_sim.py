"""Dataset tool: simulated layout, determinism, streaming writer, folder import, validation."""

from __future__ import annotations

import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from app.errors import SourceError
from app.imaging import dataset as ds
from app.imaging.dataset import Condition, NpzStreamWriter, import_folder, load_dataset, simulate_dataset


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "small.npz"
    simulate_dataset(path, volunteers=4, frames=12, labeled=1, seed=5, progress=False)
    return path


def test_layout_dtypes_and_shapes(small):
    with np.load(small, allow_pickle=False) as z:
        assert z["frames"].dtype == np.uint8 and z["frames"].shape == (48, 70, 70)
        assert z["masks"].dtype == np.uint8 and z["masks"].shape == (48, 70, 70)
        assert z["volunteer"].shape == (48,) and np.issubdtype(z["volunteer"].dtype, np.integer)
        assert z["labeled"].dtype == bool and z["labeled"].shape == (48,)
    d = load_dataset(small)
    assert len(d) == 48
    assert set(np.unique(d.masks)) <= {0, 1}
    np.testing.assert_array_equal(d.volunteer, np.repeat(np.arange(4), 12))
    np.testing.assert_array_equal(d.labeled, d.volunteer < 1)  # the first --labeled volunteers
    np.testing.assert_allclose(d.centroid_px, ds.mask_centroids(d.masks), equal_nan=True, atol=1e-4)
    assert d.condition_names[Condition.AIR_GAP] == "air_gap"
    # Air-gap / collapsed frames have empty masks, the others a vein.
    empty = ~d.masks.reshape(48, -1).any(axis=1)
    no_vein = np.isin(d.condition, [Condition.AIR_GAP, Condition.COLLAPSED])
    assert np.all(empty[no_vein])
    assert np.mean(empty[d.condition == Condition.NOMINAL]) < 0.2


def test_sessions_vary_like_a_scan(tmp_path):
    path = simulate_dataset(tmp_path / "s.npz", volunteers=6, frames=30, labeled=2, seed=0, progress=False)
    d = load_dataset(path)
    counts = np.bincount(d.condition, minlength=len(Condition))
    assert counts[Condition.NOMINAL] > 0.5 * len(d)
    assert counts[Condition.AIR_GAP] > 0 and counts[Condition.COLLAPSED] > 0 and counts[Condition.COMPRESSED] > 0
    air = d.frames[d.condition == Condition.AIR_GAP]
    assert air[:, 10:].mean() < 15
    # Frames of one volunteer differ from each other (pose, pressure, gain drift).
    f = d.frames[d.volunteer == 0].astype(float)
    assert np.mean(np.abs(np.diff(f, axis=0))) > 3


def test_deterministic_by_seed(small, tmp_path):
    again = simulate_dataset(tmp_path / "again.npz", volunteers=4, frames=12, labeled=1, seed=5, progress=False)
    a, b = load_dataset(small), load_dataset(again)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.masks, b.masks)
    other = load_dataset(
        simulate_dataset(tmp_path / "o.npz", volunteers=4, frames=12, labeled=1, seed=6, progress=False)
    )
    assert np.mean(a.frames != other.frames) > 0.5


def test_interrupted_run_leaves_nothing(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = ds.ForearmSimulator.render

    def flaky(self, state=None):
        calls["n"] += 1
        if calls["n"] > 15:
            raise KeyboardInterrupt
        return real(self, state)

    monkeypatch.setattr(ds.ForearmSimulator, "render", flaky)
    out = tmp_path / "cut.npz"
    with pytest.raises(KeyboardInterrupt):
        simulate_dataset(out, volunteers=3, frames=10, labeled=1, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_stream_writer_refuses_incomplete_members(tmp_path):
    w = NpzStreamWriter(tmp_path / "x.npz", {"a": ((3, 2), np.dtype(np.uint8))})
    w.append("a", np.zeros((2, 2), np.uint8))
    with pytest.raises(ValueError, match="2 of 3 rows"):
        w.finish()
    w.abort()
    assert list(tmp_path.iterdir()) == []
    with NpzStreamWriter(tmp_path / "y.npz", {"a": ((3, 2), np.dtype(np.float32))}) as w2:
        w2.append("a", np.arange(6, dtype=np.float32).reshape(3, 2))
        w2.finish()
    with np.load(tmp_path / "y.npz") as z:
        np.testing.assert_array_equal(z["a"], np.arange(6, dtype=np.float32).reshape(3, 2))
    with pytest.raises(SourceError, match="does not exist"):
        NpzStreamWriter(tmp_path / "nope" / "z.npz", {})


def test_stream_writer_of_unknown_length_takes_the_rows_appended(tmp_path):
    with NpzStreamWriter(tmp_path / "s.npz", {"a": ((None, 2), np.dtype(np.int16)), "b": ((2,), np.dtype(bool))}) as w:
        for k in range(5):  # more rows than any header written up front could have said
            w.append("a", np.full((k, 2), k, np.int16))
        w.append("b", np.array([True, False]))
        w.finish()
    with np.load(tmp_path / "s.npz") as z:
        assert z["a"].shape == (10, 2) and z["a"].dtype == np.int16
        np.testing.assert_array_equal(z["a"][:, 0], [1, 2, 2, 3, 3, 3, 4, 4, 4, 4])
        np.testing.assert_array_equal(z["b"], [True, False])
    assert [p.name for p in tmp_path.iterdir()] == ["s.npz"]


def test_truncated_and_corrupt_files_raise_source_error(small, tmp_path):
    data = small.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError, match="corrupt or truncated"):
        load_dataset(cut)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip file" * 10)
    with pytest.raises(SourceError, match="corrupt or truncated"):
        load_dataset(junk)
    with pytest.raises(SourceError, match="not found"):
        load_dataset(tmp_path / "missing.npz")
    partial = tmp_path / "partial.npz"
    np.savez(partial, frames=np.zeros((2, 70, 70), np.uint8))
    with pytest.raises(SourceError, match="missing member"):
        load_dataset(partial)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"frames": np.zeros((2, 64, 64), np.uint8)}, "frames must be"),
        ({"frames": np.zeros((2, 70, 70), np.float32)}, "frames must be"),
        ({"masks": np.full((2, 70, 70), 2, np.uint8)}, "0/1"),
        ({"volunteer": np.zeros(3, np.int32)}, "volunteer"),
        ({"labeled": np.zeros(2, np.uint8)}, "labeled"),
    ],
)
def test_wrong_members_are_refused(tmp_path, change, match):
    arrays = {
        "frames": np.zeros((2, 70, 70), np.uint8),
        "masks": np.zeros((2, 70, 70), np.uint8),
        "volunteer": np.zeros(2, np.int32),
        "labeled": np.zeros(2, bool),
    }
    arrays.update(change)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(SourceError, match=match):
        load_dataset(path)


def _png(path, img):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def test_import_folder(tmp_path):
    root = tmp_path / "real"
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (70, 70), dtype=np.uint8)
    mask = np.zeros((70, 70), np.uint8)
    mask[30:36, 20:30] = 255
    _png(root / "vol_a" / "001.png", frame)
    _png(root / "vol_a" / "001_mask.png", mask)
    colour = rng.integers(0, 255, (140, 100, 3), dtype=np.uint8)  # other size, colour
    _png(root / "vol_a" / "002.png", colour)
    _png(root / "vol_b" / "x.png", frame)
    _png(root / "vol_b" / "y.png", frame)
    _png(root / "vol_b" / "y_gt.png", mask)  # another tool's name for the mask of y.png
    _png(root / "vol_b" / "z_gt.png", frame)  # no z.png: a frame of its own name
    out = import_folder(root, tmp_path / "real.npz", progress=False)
    d = load_dataset(out)
    assert len(d) == 5 and d.volunteer_names == ("vol_a", "vol_b")
    np.testing.assert_array_equal(d.volunteer, [0, 0, 1, 1, 1])
    np.testing.assert_array_equal(d.labeled, [True, False, False, True, False])
    np.testing.assert_array_equal(d.masks[3], (mask > 0).astype(np.uint8))
    np.testing.assert_array_equal(d.frames[0], frame)
    np.testing.assert_array_equal(d.masks[0], (mask > 0).astype(np.uint8))
    assert d.masks[1].sum() == 0
    grey = cv2.resize(cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY), (70, 70), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(d.frames[1], grey)
    assert d.centroid_px[0] == pytest.approx([24.5, 32.5])
    assert np.all(np.isnan(d.centroid_px[1]))


def test_import_12_bit_frames_at_full_scale_and_other_image_types(tmp_path):
    root = tmp_path / "real"
    ramp = np.tile(np.linspace(0, 4095, 70).astype(np.uint16), (70, 1))  # 12-bit data in 16-bit PNGs
    _png(root / "v1" / "a.png", ramp)
    _png(root / "v1" / "b.png", ramp // 2)
    tif = np.full((70, 70), 90, np.uint8)
    _png(root / "v1" / "c.tif", tif)
    mask = np.zeros((70, 70), np.uint8)
    mask[20:30, 20:30] = 1
    _png(root / "v1" / "c_mask.png", mask)
    d = load_dataset(import_folder(root, tmp_path / "out.npz", progress=False))
    assert len(d) == 3 and d.frames[0].max() == 255  # was 15 when 16-bit PNGs were cut to their top byte
    # one mapping for the whole import: half the signal is half as bright, not stretched again
    assert abs(int(d.frames[1].max()) - 128) <= 1
    np.testing.assert_array_equal(d.frames[2], tif)
    np.testing.assert_array_equal(d.labeled, [False, False, True])


def test_import_multi_frame_files_gives_every_frame_with_its_masks(tmp_path, monkeypatch):
    import scipy.io
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    from app.imaging import sources

    root = tmp_path / "real"
    rng = np.random.default_rng(3)
    stack = rng.integers(0, 255, (3, 70, 70), dtype=np.uint8)
    masks = np.zeros_like(stack)
    for k in range(3):
        masks[k, 10 + 5 * k : 20 + 5 * k, 30:40] = 255
    (root / "v1").mkdir(parents=True)
    _png(root / "v1" / "a.png", stack[0])
    assert cv2.imwritemulti(str(root / "v1" / "loop.tif"), list(stack))
    assert cv2.imwritemulti(str(root / "v1" / "loop_mask.tif"), list(masks))
    ds = Dataset()  # a scanner's cine loop, no masks
    ds.file_meta = FileMetaDataset()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.file_meta.MediaStorageSOPClassUID = ds.SOPClassUID = "1.2.840.10008.5.1.4.1.1.3.1"
    ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID = generate_uid()
    ds.Modality = "US"
    ds.set_pixel_data(stack[:2], "MONOCHROME2", 8)
    ds.save_as(root / "v1" / "cine.dcm", enforce_file_format=True)
    (root / "v2").mkdir()
    scipy.io.savemat(root / "v2" / "sweep.mat", {"frames": stack[1:], "masks": (masks[1:] > 0)})
    ds.set_pixel_data(stack[0], "MONOCHROME2", 8)  # one image as a scanner names it, with its mask beside
    ds.save_as(root / "v2" / "IM_0001", enforce_file_format=True)
    _png(root / "v2" / "IM_0001_mask.png", masks[0])
    ds.FileSetID = "EXPORT"
    ds.save_as(root / "v2" / "DICOMDIR", enforce_file_format=True)  # the export's index: not a frame
    opened: list[str] = []
    real_open = sources.open_source
    monkeypatch.setattr(
        sources, "open_source", lambda uri, **kw: (opened.append(Path(uri).name), real_open(uri, **kw))[1]
    )
    d = load_dataset(import_folder(root, tmp_path / "out.npz", progress=True))
    assert sorted(opened) == ["IM_0001", "cine.dcm", "loop.tif", "sweep.mat"]  # each multi-frame file read once
    assert len(d) == 9  # was 2: the first page of the TIFF and a.png; the DICOM and .mat files unread
    np.testing.assert_array_equal(d.volunteer, [0, 0, 0, 0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(d.labeled, [False, False, False, True, True, True, True, True, True])
    np.testing.assert_array_equal(d.frames[6], stack[0])  # IM_0001, sorted before sweep.mat
    np.testing.assert_array_equal(d.masks[6], (masks[0] > 0).astype(np.uint8))
    np.testing.assert_array_equal(d.frames[1:3], stack[:2])  # cine.dcm
    np.testing.assert_array_equal(d.frames[3:6], stack)  # loop.tif, every page in order
    np.testing.assert_array_equal(d.masks[3:6], (masks > 0).astype(np.uint8))
    np.testing.assert_array_equal(d.frames[7:], stack[1:])  # sweep.mat
    np.testing.assert_array_equal(d.masks[7:], (masks[1:] > 0).astype(np.uint8))
    assert d.centroid_px[4] == pytest.approx([34.5, 19.5])


def test_import_corrupt_png_names_the_file(tmp_path):
    root = tmp_path / "real"
    _png(root / "v1" / "a.png", np.zeros((70, 70), np.uint8))
    bad = root / "v1" / "b.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage")
    with pytest.raises(SourceError, match="b.png"):
        import_folder(root, tmp_path / "out.npz", progress=False)
    assert not (tmp_path / "out.npz").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["real"]
    (root / "v1" / "b.png").unlink()
    _png(root / "v1" / "c_mask.png", np.zeros((70, 70), np.uint8))
    with pytest.raises(SourceError, match="without a frame"):
        import_folder(root, tmp_path / "out.npz", progress=False)
    with pytest.raises(SourceError, match="no frames"):
        import_folder(tmp_path / "real" / "v1", tmp_path / "out.npz", progress=False)


def test_cli_simulate_info_and_errors(tmp_path, capsys):
    out = tmp_path / "cli.npz"
    rc = main(["dataset", "simulate", "--out", str(out), "--volunteers", "2", "--frames", "3", "--labeled", "1"])
    assert rc == 0 and zipfile.is_zipfile(out)
    assert "6 frames" in capsys.readouterr().out
    assert main(["dataset", "info", str(out)]) == 0
    assert '"labeled_frames": 3' in capsys.readouterr().out
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"nope")
    assert main(["dataset", "info", str(bad)]) == 2
    assert "corrupt" in capsys.readouterr().err
    assert main(["dataset", "simulate", "--out", str(out), "--labeled", "50"]) == 2


def test_contact_sheet(tmp_path):
    from app.imaging.contact_sheet import CONDITIONS, write_contact_sheet

    out = write_contact_sheet(tmp_path / "sheet.png", columns=1)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > len(CONDITIONS) * 210 and img.shape[1] > 420


def test_killed_run_leaves_no_file_that_looks_complete(tmp_path):
    """SIGKILL mid-run: the output name never appears; only hidden temporaries remain."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    out = tmp_path / "killed.npz"
    root = Path(__file__).resolve().parents[2]
    code = (
        "from app.imaging.dataset import simulate_dataset; import sys; "
        "simulate_dataset(sys.argv[1], volunteers=200, frames=30, labeled=10, progress=False)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(out)], cwd=root, env={**os.environ, "PYTHONPATH": str(root)}
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            tmp = [p for p in tmp_path.iterdir() if p.name.startswith(".killed.npz.")]
            if tmp and (tmp[0] / "frames.rows").exists() and (tmp[0] / "frames.rows").stat().st_size > 200_000:
                break
            if proc.poll() is not None:
                pytest.fail("the simulation ended before it could be killed")
            time.sleep(0.05)
        else:
            pytest.fail("the simulation did not start writing within 60 s")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert not out.exists()
    assert all(p.name.startswith(".") for p in tmp_path.iterdir())
    with pytest.raises(SourceError, match="not found"):
        load_dataset(out)


def test_cli_min_lumen_mm_moves_only_labels(tmp_path, capsys):
    base = ["dataset", "simulate", "--volunteers", "3", "--frames", "30", "--labeled", "3", "--seed", "27"]
    assert main([*base, "--out", str(tmp_path / "target.npz"), "--min-lumen-mm", "0.8", "--no-progress"]) == 0
    assert main([*base, "--out", str(tmp_path / "every.npz"), "--no-progress"]) == 0
    target, every = load_dataset(tmp_path / "target.npz"), load_dataset(tmp_path / "every.npz")
    np.testing.assert_array_equal(target.frames, every.frames)
    vein_t = target.masks.reshape(len(target), -1).any(1)
    vein_e = every.masks.reshape(len(every), -1).any(1)
    assert not (vein_t & ~vein_e).any()  # the 0.8 mm rule never adds a label
    assert (vein_e & ~vein_t).any()  # and removes those of lumens 0.54-0.8 mm tall
    np.testing.assert_array_equal(target.masks[vein_t], every.masks[vein_t])
    np.testing.assert_array_equal(
        target.masks,
        load_dataset(
            simulate_dataset(
                tmp_path / "lib.npz", volunteers=3, frames=30, labeled=3, seed=27, progress=False, min_lumen_mm=0.8
            )
        ).masks,
    )
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "bad.npz"), "--min-lumen-mm", "-1"]) == 2
    assert "--min-lumen-mm" in capsys.readouterr().err
    assert not (tmp_path / "bad.npz").exists()
    with pytest.raises(ValueError, match="min_lumen_mm"):
        simulate_dataset(tmp_path / "bad.npz", volunteers=1, frames=1, min_lumen_mm=float("nan"), progress=False)


def test_flat_deep_population_draws_flat_deep_dim_veins_from_the_same_volunteers():
    from app.imaging.anatomy import POPULATIONS, Volunteer

    assert POPULATIONS["forearm"] == Volunteer.sample
    for i in range(200):
        base, hard = Volunteer.sample(51, i), POPULATIONS["flat-deep"](51, i)
        assert hard == POPULATIONS["flat-deep"](51, i)  # deterministic
        assert 7.0 <= hard.vein_depth_mm <= 12.0
        assert (
            0.3 <= hard.vein_half_height_mm <= 0.6 * hard.vein_half_width_mm + 1e-9 or hard.vein_half_height_mm == 0.3
        )
        gap_mm = hard.fascia_depth_mm - (hard.vein_depth_mm + hard.vein_half_height_mm)
        assert 0.4 <= gap_mm <= 2.0  # just above the fascia
        assert hard.bone_depth_mm >= hard.fascia_depth_mm + 8.0
        # The rest of the volunteer is the forearm draw's: only the vein's placement and the gain change.
        assert (hard.vein_half_width_mm, hard.fat_echo, hard.lumen_echo, hard.vein_collapse_mm) == (
            base.vein_half_width_mm, base.fat_echo, base.lumen_echo, base.vein_collapse_mm,
        )  # fmt: skip
    gains = np.array([POPULATIONS["flat-deep"](51, i).gain_db for i in range(200)])
    assert -4.0 < gains.mean() < -2.0


def test_cli_population_flat_deep_and_an_unknown_one(tmp_path, capsys):
    base = [
        "dataset",
        "simulate",
        "--volunteers",
        "4",
        "--frames",
        "10",
        "--labeled",
        "4",
        "--seed",
        "7",
        "--no-progress",
    ]
    assert main([*base, "--out", str(tmp_path / "hard.npz"), "--population", "flat-deep"]) == 0
    assert main([*base, "--out", str(tmp_path / "std.npz")]) == 0
    hard, std = load_dataset(tmp_path / "hard.npz"), load_dataset(tmp_path / "std.npz")
    np.testing.assert_array_equal(
        std.frames, load_dataset(simulate_dataset(tmp_path / "lib.npz", 4, 10, 4, seed=7, progress=False)).frames
    )

    # Flatter veins: the labeled lumens are fewer pixel rows tall.
    def median_rows(d):
        m = d.masks[d.masks.reshape(len(d), -1).any(1)]
        return np.median(m.any(2).sum(1))

    assert median_rows(hard) < median_rows(std)
    with pytest.raises(ValueError, match="unknown population"):
        simulate_dataset(tmp_path / "x.npz", 1, 1, 0, population="thin", progress=False)
    with pytest.raises(SystemExit):
        main([*base, "--out", str(tmp_path / "x.npz"), "--population", "thin"])
    assert "invalid choice" in capsys.readouterr().err and not (tmp_path / "x.npz").exists()


def test_import_cuts_grabbed_screens_to_the_roi_frames_masks_and_stacks_alike(tmp_path):
    root = tmp_path / "grabbed"
    rng = np.random.default_rng(1)
    screen = np.zeros((120, 160), np.uint8)
    screen[2:10, 5:150] = 255  # the scanner's text
    screen[20:90, 30:100] = rng.integers(0, 200, (70, 70), dtype=np.uint8)  # the picture
    mask = np.zeros_like(screen)
    mask[40:50, 50:70] = 255
    _png(root / "v" / "a.png", screen)
    _png(root / "v" / "a_mask.png", mask)  # drawn on the whole screen
    _png(root / "v" / "b.png", screen)
    _png(root / "v" / "b_mask.png", mask[20:90, 30:100])  # drawn on the picture alone
    assert cv2.imwritemulti(str(root / "v" / "c.tif"), [screen, screen])  # a multi-page stack
    assert cv2.imwritemulti(str(root / "v" / "c_mask.tif"), [mask, mask])
    out = tmp_path / "g.npz"
    assert main(["dataset", "import", str(root), "--out", str(out), "--roi", "30,20,100,90", "--no-progress"]) == 0
    d = load_dataset(out)
    assert len(d) == 4 and d.labeled.all()
    for k in range(4):
        np.testing.assert_array_equal(d.frames[k], screen[20:90, 30:100])
        np.testing.assert_array_equal(d.masks[k], (mask[20:90, 30:100] > 0).astype(np.uint8))
    with pytest.raises(SourceError, match="lies outside the (image|mask) of 160 x 120 px"):
        import_folder(root, tmp_path / "bad.npz", progress=False, roi=(30, 20, 200, 90))
    assert not (tmp_path / "bad.npz").exists()


def test_stream_writer_members_given_whole_sit_beside_the_streamed_ones(tmp_path):
    out = tmp_path / "w.npz"
    with NpzStreamWriter(out, {"rows": ((None, 3), np.float64)}, compresslevel=6) as w:
        w.append("rows", np.ones((2, 3)))
        w.put("name", np.array("openvino-int8"))
        with pytest.raises(ValueError, match="already declared"):
            w.put("rows", np.zeros(1))
        w.finish()
    d = np.load(out)
    assert d["rows"].shape == (2, 3) and d["name"].shape == () and str(d["name"]) == "openvino-int8"

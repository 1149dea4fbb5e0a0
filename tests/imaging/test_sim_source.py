"""The sim: frame source: URI parsing, free-running, coupling to the robot through FK."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from app.errors import AxisConnectionError, SourceError
from app.imaging.sim_source import ArmPlacement, SimSource, parse_sim_uri
from app.imaging.source import FrameSource, SourceState

CONTACT_Q2_MM = 125.0 - ArmPlacement().crest_z_mm  # probe face at z = 125 mm at home (URDF)


@pytest.fixture(scope="module")
def kinematics():
    from app.kinematics.puncture import Kinematics

    return Kinematics.load()


def test_parse_uri():
    u = parse_sim_uri("sim:?seed=3&volunteer=5&fps=30")
    assert (u.seed, u.volunteer, u.fps, u.realtime, u.frames, u.artery) == (3, 5, 30.0, True, None, None)
    u = parse_sim_uri("sim:?realtime=0&artery=1&frames=4")
    assert (u.realtime, u.artery, u.frames) == (False, True, 4)
    assert parse_sim_uri("sim:") == parse_sim_uri("sim:?")
    u = parse_sim_uri("sim:?vein_mm=1.2&depth_mm=8&gel_mm=0")
    assert (u.vein_mm, u.depth_mm, u.gel_mm) == (1.2, 8.0, 0.0)
    with SimSource("sim:?vein_mm=3.5&depth_mm=9&realtime=0") as big:
        v = big.simulator.volunteer
        assert v.vein_half_width_mm == pytest.approx(1.75) and v.vein_depth_mm == pytest.approx(9.0)
    for bad, match in [
        ("sim:?colour=3", "unknown option"),
        ("sim:?fps=fast", "not a valid value"),
        ("sim:?fps=0", "fps"),
        ("sim:?artery=maybe", "not a valid value"),
        ("igtl://localhost:18944", "not a sim: URI"),
        ("sim:/some/path", "no path"),
        ("sim:?vein_mm=9", "vein_mm"),
        ("sim:?depth_mm=1", "depth_mm"),
    ]:
        with pytest.raises(SourceError, match=match):
            parse_sim_uri(bad)


def test_free_running_source_gives_frames_with_truth():
    src = SimSource("sim:?seed=1&volunteer=2&realtime=0&frames=3")
    assert isinstance(src, FrameSource)
    with pytest.raises(SourceError, match="not open"):
        src.read()
    seen = []
    unsubscribe = src.subscribe(seen.append)
    with src:
        assert src.status().state == SourceState.STREAMING
        frames = list(src)
        assert src.status().state == SourceState.ENDED
        assert src.read() is None
    assert src.status().state == SourceState.CLOSED
    assert [f.index for f in frames] == [0, 1, 2] and len(seen) == 3
    unsubscribe()
    f = frames[0]
    assert f.image.shape == (70, 70) and f.image.dtype == np.uint8
    assert f.truth.mask.sum() > 0 and f.truth.centroid_px is not None
    assert f.truth.centroid_base_m is None  # no robot: no base frame
    assert f.timestamp_s == 0.0 and frames[1].timestamp_s == pytest.approx(1 / 30)
    # Deterministic: a second source with the same URI gives the same frames.
    with SimSource("sim:?seed=1&volunteer=2&realtime=0&frames=3") as again:
        np.testing.assert_array_equal(again.read().image, f.image)


def test_realtime_source_paces_frames_and_respects_the_timeout():
    with SimSource("sim:?fps=50") as src:
        t0 = time.monotonic()
        for _ in range(6):
            src.read(timeout_s=1.0)
        assert time.monotonic() - t0 >= 5 / 50 * 0.9
    with SimSource("sim:?fps=0.5") as slow:
        slow.read()
        t0 = time.monotonic()
        slow.read(timeout_s=0.05)  # due in 2 s, but never waits beyond the timeout
        assert time.monotonic() - t0 < 0.5


def _coupled(kinematics, positions, uri="sim:?seed=0&volunteer=2&realtime=0"):
    src = SimSource(uri, positions=lambda: positions, kinematics=kinematics)
    src.open()
    return src


def test_axis2_sets_contact_and_pressure(kinematics):
    pos = {1: 50.0, 2: 20.0, 3: 50.0, 4: 0.0, 5: 10.0, 6: 0.0}
    src = _coupled(kinematics, pos)
    vein_x = src.simulator.vein_course(0.0)[0]
    pos[1] = 50.0 + vein_x
    lifted = src.read()
    assert lifted.meta["indentation_mm"] == pytest.approx(-(CONTACT_Q2_MM - 20.0), abs=1e-6)
    assert lifted.image[10:].mean() < 15 and lifted.truth.mask.sum() == 0

    pos[2] = CONTACT_Q2_MM + 0.8
    touching = src.read()
    assert touching.image.mean() > 50
    assert touching.truth.mask.sum() > 0

    collapse = src.simulator.volunteer.vein_collapse_mm
    pos[2] = CONTACT_Q2_MM + 0.8 + 1.2 * collapse
    pressed = src.read()
    assert pressed.meta["collapsed"] and pressed.truth.mask.sum() == 0
    src.close()


def test_axis1_moves_the_cross_section_and_truth_follows_in_base(kinematics):
    pos = {1: 50.0, 2: CONTACT_Q2_MM + 0.8, 3: 50.0, 4: 0.0, 5: 10.0, 6: 0.0}
    src = _coupled(kinematics, pos)
    pos[1] = 50.0 + src.simulator.vein_course(0.0)[0]
    a = src.read()
    pos[1] += 2.0
    b = src.read()
    dx_px = 2.0 / src.simulator.probe.dx_mm
    assert b.truth.centroid_px[0] == pytest.approx(a.truth.centroid_px[0] - dx_px, abs=0.7)
    # The vein does not move in the base frame when the probe moves over it.
    pa, pb = np.array(a.truth.centroid_base_m), np.array(b.truth.centroid_base_m)
    assert np.linalg.norm(pa - pb) * 1e3 < 0.3
    # And the base-frame truth agrees with the kinematics' own pixel -> base chain.
    col, row = b.truth.centroid_px
    expected_mm = kinematics.pixel_to_base_mm(col, row, pos)
    np.testing.assert_allclose(pb * 1e3, expected_mm, atol=1e-6)
    src.close()


def test_axis6_makes_the_needle_visible(kinematics):
    pos = {1: 50.0, 2: CONTACT_Q2_MM + 0.8, 3: 50.0, 4: 0.0, 5: 10.0, 6: 0.0}
    src = _coupled(kinematics, pos)
    retracted = src.read()
    assert retracted.meta["needle"] is None or abs(retracted.meta["needle"]["tip_mm"][2]) > 5
    col = kinematics.needle_column_px()
    peaks = {}
    for q6 in (0.0, 30.0):
        pos[6] = q6
        f = src.read()
        tip = f.meta["needle"]
        peaks[q6] = f.image[:, int(col) - 2 : int(col) + 3]
        if q6 > 0:
            assert tip is not None and tip["tip_mm"][2] < 0  # past the slice
    # Inserted: where the shaft crosses the slice the needle column brightens (dot + tail).
    diff = peaks[30.0].astype(int) - peaks[0.0].astype(int)
    assert diff.max() > 60
    assert (diff > 40).sum() >= 3
    src.close()


def test_couples_to_simulated_axes_backend(kinematics):
    from app.axes.sim import SimulatedAxes

    axes = SimulatedAxes(initial_positions={1: 50.0, 2: CONTACT_Q2_MM + 1.0, 3: 50.0, 4: 0.0, 5: 0.0, 6: 0.0})
    axes.connect()
    try:
        src = SimSource("sim:?realtime=0", positions=axes, kinematics=kinematics)
        with src:
            f = src.read()
        assert f.meta["indentation_mm"] == pytest.approx(1.0, abs=0.01)
        assert f.truth.centroid_base_m is not None
    finally:
        axes.close()


def test_bad_positions_give_an_error_not_a_frame(kinematics):
    pos = {1: 50.0, 2: CONTACT_Q2_MM + 1.0, 3: 50.0, 4: 0.0, 5: 0.0, 6: math.nan}
    src = _coupled(kinematics, pos)
    with pytest.raises(SourceError, match="not finite"):
        src.read()
    assert src.status().state == SourceState.ERROR
    pos[6] = 0.0
    assert src.read() is not None
    assert src.status().state == SourceState.STREAMING

    def lost():
        raise AxisConnectionError("bus lost")

    dead = SimSource("sim:?realtime=0", positions=lost, kinematics=kinematics)
    dead.open()
    with pytest.raises(SourceError, match="bus lost"):
        dead.read()
    with pytest.raises(SourceError, match="callable"):
        SimSource("sim:", positions=42)
    partial = SimSource("sim:?realtime=0", positions=lambda: {1: 50.0, 2: 40.0}, kinematics=kinematics)
    partial.open()
    with pytest.raises(SourceError, match=r"lack axes \[3, 4, 5, 6\]"):
        partial.read()


def test_source_factory_builds_the_sim_source():
    from app.imaging.sources import open_source

    src = open_source("sim:?volunteer=1&realtime=0&frames=2", fps=10.0)
    try:
        assert isinstance(src, SimSource) and src.options.fps == 10.0 and src.options.volunteer == 1
        frames = list(src)
        assert len(frames) == 2 and frames[1].timestamp_s == pytest.approx(0.1)
    finally:
        src.close()
    with pytest.raises(SourceError, match="unknown sim option"):
        SimSource.from_uri("sim:", loop=True)

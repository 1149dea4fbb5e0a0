"""Forearm B-mode simulator: geometry of the ground truth, pressure, contact, determinism, speckle."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import ConfigError
from app.imaging.anatomy import Volunteer
from app.imaging.simulator import ForearmSimulator, Needle, ProbeGeometry, ProbePose, ScanState

_SIMS: dict[tuple[int, int, bool | None], ForearmSimulator] = {}


def sim_for(index: int, seed: int = 0, artery: bool | None = None) -> ForearmSimulator:
    key = (seed, index, artery)
    if key not in _SIMS:
        v = Volunteer.sample(seed, index)
        if artery is not None:
            v = replace(v, artery=artery)
        _SIMS[key] = ForearmSimulator(v, ProbeGeometry())
    return _SIMS[key]


def over_vein(sim: ForearmSimulator, press_fraction: float, **kw) -> ScanState:
    """State with the probe centred over the vein, pressing ``press_fraction`` x collapse above it."""
    x_v = sim.vein_course(0.0)[0]
    sag = float(sim.skin_sag_mm(np.array([x_v]))[0])
    pose = ProbePose(indentation_mm=sag + press_fraction * sim.volunteer.vein_collapse_mm, lateral_mm=x_v)
    return ScanState(pose=pose, **kw)


def test_frame_types_and_shapes():
    f = sim_for(0).render(over_vein(sim_for(0), 0.2))
    assert f.image.shape == (70, 70) and f.image.dtype == np.uint8
    assert f.mask.shape == (70, 70) and f.mask.dtype == np.uint8
    assert set(np.unique(f.mask)) <= {0, 1}
    assert f.mask.sum() > 0 and f.centroid_px is not None and f.vein is not None


@pytest.mark.parametrize("index", [0, 1, 2, 3, 5])
def test_mask_matches_ellipse_area_and_centroid(index):
    sim = sim_for(index)
    f = sim.render(over_vein(sim, 0.2, gel_mm=3.0))
    v = f.vein
    expected_px = math.pi * v.half_width_px * v.half_height_px
    assert f.mask.sum() == pytest.approx(expected_px, rel=0.2, abs=4)
    cx, cy = f.centroid_px
    assert cx == pytest.approx(v.center_px[0], abs=0.5)
    assert cy == pytest.approx(v.center_px[1], abs=0.5)
    # Depth of the vein within the 3-12 mm (the tissue compresses a little).
    assert 2.0 <= v.center_mm[1] <= 12.5


def test_pressure_flattens_then_collapses_the_vein():
    sim = sim_for(2)
    aspects, areas, mask_px = [], [], []
    for frac in np.linspace(0.0, 0.8, 12):
        f = sim.render(over_vein(sim, float(frac)))
        aspects.append(f.vein.aspect_ratio)
        areas.append(f.vein.area_mm2)
        mask_px.append(int(f.mask.sum()))
    assert all(np.diff(aspects) < 0), aspects
    assert all(np.diff(areas) < 0), areas
    assert mask_px[-1] < 0.5 * mask_px[0]
    collapsed = sim.render(over_vein(sim, 1.1))
    assert collapsed.vein is None and collapsed.collapsed
    assert collapsed.mask.sum() == 0 and collapsed.centroid_px is None


@settings(max_examples=25, deadline=None)
@given(index=st.integers(0, 7), a=st.floats(0.0, 0.97), b=st.floats(0.0, 0.97))
def test_more_pressure_never_rounds_or_enlarges_the_vein(index, a, b):
    sim = sim_for(index)
    lo, hi = sorted((a, b))
    x_v = sim.vein_course(0.0)[0]
    base = float(sim.skin_sag_mm(np.array([x_v]))[0])
    c = sim.volunteer.vein_collapse_mm
    g_lo, _ = sim.vein_geometry(ProbePose(indentation_mm=base + lo * c, lateral_mm=x_v))
    g_hi, _ = sim.vein_geometry(ProbePose(indentation_mm=base + hi * c, lateral_mm=x_v))
    if g_hi is None:
        return  # collapsed at the higher pressure: the strongest flattening
    assert g_lo is not None
    assert g_hi.aspect_ratio <= g_lo.aspect_ratio + 1e-12
    assert g_hi.area_mm2 <= g_lo.area_mm2 + 1e-12


def test_same_seed_same_frame_other_seed_differs():
    state = over_vein(sim_for(1), 0.2, frame_index=7)
    a = sim_for(1).render(state).image
    b = ForearmSimulator(Volunteer.sample(0, 1), ProbeGeometry()).render(state).image
    np.testing.assert_array_equal(a, b)
    other = ForearmSimulator(Volunteer.sample(1, 1), ProbeGeometry()).render(state).image
    assert np.mean(np.abs(a.astype(int) - other.astype(int))) > 10
    assert Volunteer.sample(0, 1) != Volunteer.sample(0, 2)


def test_frames_decorrelate_partially_with_the_frame_index():
    sim = sim_for(1)
    a = sim.render(over_vein(sim, 0.2, frame_index=0)).image.astype(float)
    b = sim.render(over_vein(sim, 0.2, frame_index=1)).image.astype(float)
    corr = np.corrcoef(a.ravel(), b.ravel())[0, 1]
    assert 0.7 < corr < 0.999


def test_air_gap_is_black_and_has_no_vein():
    sim = sim_for(0)
    nominal = sim.render(over_vein(sim, 0.2))
    air = sim.render(ScanState(pose=ProbePose(indentation_mm=-2.0, lateral_mm=nominal.vein.center_mm[0]), gel_mm=0.5))
    assert nominal.image.mean() > 60
    assert air.image[10:].mean() < 15  # below the lens reverberations
    assert air.mask.sum() == 0 and air.centroid_px is None and air.contact_fraction == 0.0


def test_partial_contact_blackens_one_side():
    sim = sim_for(3)
    x_v = sim.vein_course(0.0)[0]
    lateral = x_v + 5.0
    edge_left = float(sim.skin_sag_mm(np.array([lateral - 7.2]))[0])
    edge_right = float(sim.skin_sag_mm(np.array([lateral + 7.2]))[0])
    assert edge_right > edge_left
    f = sim.render(ScanState(pose=ProbePose(indentation_mm=0.5 * edge_right, lateral_mm=lateral), gel_mm=0.0))
    assert 0.1 < f.contact_fraction < 1.0
    assert f.image[15:, -5:].mean() < 15  # uncoupled side
    assert f.image[15:, :10].mean() > 50


def test_artery_is_not_vein():
    sim = sim_for(0, artery=True)
    v = sim.volunteer
    x_v = sim.vein_course(0.0)[0]
    lateral = 0.5 * (x_v + v.artery_x_mm)
    f = sim.render(ScanState(pose=ProbePose(indentation_mm=1.0, lateral_mm=lateral)))
    assert f.artery_mask.sum() > 20
    assert f.mask.sum() > 0
    assert not np.any(f.mask & f.artery_mask)
    cx, cy = f.centroid_px
    assert math.hypot(cx - f.vein.center_px[0], cy - f.vein.center_px[1]) < 0.6


def test_artery_pulsates_and_resists_pressure():
    sim = sim_for(0, artery=True)
    x_a = sim.volunteer.artery_x_mm
    radii = [sim.artery_geometry(ProbePose(1.0, x_a), t).half_height_mm for t in np.linspace(0, 1.2, 25)]
    assert max(radii) > 1.05 * min(radii)
    soft = sim.artery_geometry(ProbePose(1.0, x_a), 0.5)
    hard = sim.artery_geometry(ProbePose(4.0, x_a), 0.5)
    assert hard.half_width_mm == pytest.approx(soft.half_width_mm)
    assert hard.aspect_ratio == pytest.approx(1.0)


def test_lumen_is_dark_and_skin_line_bright():
    sim = sim_for(1)
    f = sim.render(over_vein(sim, 0.1))
    mask = f.mask.astype(bool)
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max(), cols.min(), cols.max()
    ring = np.zeros_like(mask)
    ring[max(r0 - 4, 0) : r1 + 5, max(c0 - 6, 0) : c1 + 7] = True
    ring &= ~mask
    assert f.image[mask].mean() < 0.6 * f.image[ring].mean()
    assert f.image[:2].mean() > f.image[5:40].mean() + 20  # skin entry echo


def test_speckle_is_fully_developed():
    """At a fixed pixel, independent scatterer realisations give log-Rayleigh statistics.

    The log of a Rayleigh envelope has a standard deviation of 5.57 dB; on the display
    that is ``5.57 * 255 / DR`` grey levels, reduced somewhat by the scan converter's
    area averaging of correlated samples.
    """
    sim = sim_for(4)
    v = sim.volunteer
    frames = np.stack([sim.render(over_vein(sim, 0.2, frame_index=i, decorrelation=1.0)).image for i in range(40)])
    region = frames[:, 45:60, 5:65].astype(float)  # muscle, away from the vein
    std = region.std(axis=0)
    ok = region.mean(axis=0) > 40  # away from clipping at black
    expected = 5.57 * 255.0 / v.dynamic_range_db
    assert 0.5 * expected < np.median(std[ok]) < 1.1 * expected


def test_axial_psf_width_follows_the_bandwidth():
    """Independent check: the envelope of a Gaussian pulse-echo spectrum, by inverse FFT."""
    p = ProbeGeometry()
    f0 = p.center_frequency_mhz * 1e6
    fs = 400e6
    n = 1 << 14
    f = np.fft.fftfreq(n, 1 / fs)
    half_bw = p.fractional_bandwidth * f0 / 2  # -6 dB (amplitude 1/2) half-width
    sigma_f = half_bw / math.sqrt(2 * math.log(2))
    spectrum = np.exp(-0.5 * ((f - f0) / sigma_f) ** 2)  # analytic signal: positive frequencies only
    env = np.abs(np.fft.ifft(spectrum))
    env = np.fft.fftshift(env) / env.max()
    fwhm_s = np.count_nonzero(env >= 0.5) / fs
    fwhm_mm = 1540.0 * fwhm_s / 2 * 1e3
    assert 2.355 * p.axial_sigma_mm == pytest.approx(fwhm_mm, rel=0.05)
    assert p.wavelength_mm == pytest.approx(0.2053, abs=1e-3)
    assert p.lateral_sigma_mm(p.focus_mm) < p.lateral_sigma_mm(p.depth_mm)


def test_needle_crossing_shows_bright_dot_only_once_through_the_slice():
    sim = sim_for(2)
    state = over_vein(sim, 0.2)
    vein, _ = sim.vein_geometry(state.pose)
    x, z = vein.center_mm
    col, row = sim.probe.mm_to_pixel(x, z - 1.5)
    c, r = int(round(col)), int(round(row))

    def peak(needle):
        img = sim.render(replace(state, needle=needle)).image
        return int(img[r - 3 : r + 4, c - 3 : c + 4].max())

    before = peak(Needle.crossing(x, z - 1.5, advance_mm=-5.0))
    through = peak(Needle.crossing(x, z - 1.5, advance_mm=3.0))
    none = peak(None)
    assert through >= 230 and through > none + 40
    assert before <= none + 10


def test_in_plane_needle_is_a_bright_line():
    sim = sim_for(2)
    state = over_vein(sim, 0.2)
    img0 = sim.render(state).image.astype(int)
    img = sim.render(replace(state, needle=Needle.in_plane(0.0, 8.0, angle_deg=17.0))).image.astype(int)
    # Along the shaft (left of the tip, rising) the image brightens.
    brighter = 0
    for x_mm in np.linspace(-6.0, -1.0, 6):
        z_mm = 8.0 + x_mm * math.tan(math.radians(17.0))
        col, row = sim.probe.mm_to_pixel(x_mm, z_mm - 0.4)
        c, r = int(round(col)), int(round(row))
        brighter += img[r - 1 : r + 2, c].max() > img0[r - 1 : r + 2, c].max() + 30
    assert brighter >= 5


def test_bad_values_are_refused():
    with pytest.raises(ValueError, match="finite"):
        ProbePose(indentation_mm=float("nan"))
    with pytest.raises(ValueError, match="yaw"):
        ProbePose(yaw_deg=89.0)
    with pytest.raises(ValueError, match="unit vector"):
        Needle(tip_mm=(0, 0, 0), direction=(1.0, 1.0, 0.0))
    with pytest.raises(ValueError):
        ScanState(decorrelation=1.5)
    with pytest.raises(ValueError, match="vein"):
        replace(Volunteer.sample(0, 0), vein_half_width_mm=10.0)


def test_probe_geometry_reads_the_calibration(tmp_path):
    p = ProbeGeometry.load()
    assert (p.rows, p.cols, p.width_mm, p.depth_mm) == (70, 70, 14.4, 24.0)
    bad = tmp_path / "probe.toml"
    bad.write_text("[image]\nwidth_mm = -3\n")
    with pytest.raises(ConfigError, match="width_mm"):
        ProbeGeometry.load(str(bad))
    with pytest.raises(ConfigError, match="not found"):
        ProbeGeometry.load(str(tmp_path / "missing.toml"))
    # pixel <-> mm round trip with the calibration's convention (pixel 0 centre at dx/2 from the edge)
    assert p.mm_to_pixel(*p.pixel_to_mm(12.0, 33.0)) == pytest.approx((12.0, 33.0))
    assert p.pixel_to_mm(0, 0)[0] == pytest.approx(-7.2 + 14.4 / 140)


@settings(max_examples=40, deadline=None)
@given(
    index=st.integers(0, 5),
    indentation=st.floats(-3.0, 12.0),
    lateral=st.floats(-25.0, 25.0),
    along=st.floats(-60.0, 60.0),
    yaw=st.floats(-40.0, 40.0),
    gel=st.floats(0.0, 1.0),
    frame=st.integers(0, 10_000),
)
def test_any_pose_gives_a_valid_frame(index, indentation, lateral, along, yaw, gel, frame):
    sim = sim_for(index)
    pose = ProbePose(indentation_mm=indentation, lateral_mm=lateral, along_mm=along, yaw_deg=yaw)
    f = sim.render(ScanState(pose=pose, gel_mm=gel, frame_index=frame, time_s=frame / 30))
    assert f.image.shape == (70, 70) and f.image.dtype == np.uint8
    assert set(np.unique(f.mask)) <= {0, 1}
    assert not np.any(f.mask & f.artery_mask)
    if f.contact_fraction == 0.0:
        assert f.mask.sum() == 0 and f.image[12:].mean() < 20
    if f.centroid_px is not None:
        assert 0 <= f.centroid_px[0] <= 69 and 0 <= f.centroid_px[1] <= 69


def _below_minus_beside(volunteer_index: int) -> float:
    """Mean grey under a 3 mm vein minus beside it at the same depth (20 independent speckles)."""
    v = Volunteer.sample(0, volunteer_index).with_vein(diameter_mm=3.0)
    sim = ForearmSimulator(v, ProbeGeometry())
    x = sim.vein_course(0.0)[0]
    sag = float(sim.skin_sag_mm(np.array([x]))[0])
    frames = [sim.render(ScanState(pose=ProbePose(sag + 0.1, x), frame_index=k, decorrelation=1.0)) for k in range(20)]
    mean = np.mean([f.image.astype(float) for f in frames], axis=0)
    g = frames[0].vein
    c, r = g.center_px
    r0, c0, c1 = int(r + g.half_height_px + 3), int(c - 0.6 * g.half_width_px), int(c + 0.6 * g.half_width_px) + 1
    below = mean[r0 : r0 + 8, c0:c1].mean()
    beside = np.r_[
        mean[r0 : r0 + 8, max(c0 - 15, 0) : max(c0 - 8, 0)].ravel(), mean[r0 : r0 + 8, c1 + 8 : c1 + 15].ravel()
    ]
    return float(below - beside.mean())


def test_posterior_acoustic_enhancement_comes_from_blood(monkeypatch):
    """Blood attenuates less than tissue, so the band under a vein brightens; with blood
    given tissue attenuation (the control) most of that brightening goes away."""
    import app.imaging.simulator as simulator_module

    physical = np.mean([_below_minus_beside(i) for i in range(6)])
    monkeypatch.setattr(simulator_module, "BLOOD_ATTENUATION_DB_CM_MHZ", 0.85)
    control = np.mean([_below_minus_beside(i) for i in range(6)])
    assert physical > 8.0
    assert physical - control > 4.0, (physical, control)


def _heights_under_pressure(sim: ForearmSimulator) -> tuple[np.ndarray, np.ndarray]:
    fracs = np.linspace(0.0, 1.0, 201)
    heights = []
    for frac in fracs:
        g, _ = sim.vein_geometry(over_vein(sim, float(frac)).pose)
        heights.append(2 * g.half_height_mm if g is not None else 0.0)
    return fracs, np.array(heights)


NEEDLE_21G_MM = 0.8


def test_the_label_threshold_is_what_the_probe_resolves_or_a_larger_target_size():
    p = sim_for(2).probe
    # One image row plus the axial FWHM: between one and two rows of the 70-row image.
    assert p.dz_mm < p.resolvable_lumen_mm < 2 * p.dz_mm
    assert sim_for(2).label_lumen_mm == p.resolvable_lumen_mm
    assert ForearmSimulator(sim_for(2).volunteer, p, min_lumen_mm=0.3).label_lumen_mm == p.resolvable_lumen_mm
    needle = ForearmSimulator(sim_for(2).volunteer, p, min_lumen_mm=NEEDLE_21G_MM)
    assert needle.label_lumen_mm == NEEDLE_21G_MM
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="min_lumen_mm"):
            ForearmSimulator(sim_for(2).volunteer, p, min_lumen_mm=bad)


@pytest.mark.parametrize("min_lumen_mm", [0.0, NEEDLE_21G_MM])
def test_a_lumen_thinner_than_the_label_threshold_is_drawn_but_not_labeled(min_lumen_mm):
    sim = ForearmSimulator(sim_for(2).volunteer, ProbeGeometry(), min_lumen_mm=min_lumen_mm)
    fracs, heights = _heights_under_pressure(sim)
    thin = np.nonzero((heights > 0) & (heights < sim.label_lumen_mm))[0]
    tall = np.nonzero(heights >= sim.label_lumen_mm)[0]
    assert thin.size and tall.size
    f_thin = sim.render(over_vein(sim, float(fracs[thin[0]])))
    assert f_thin.vein is not None and not f_thin.collapsed and not f_thin.resolved
    assert f_thin.mask.sum() == 0 and f_thin.centroid_px is None
    f_tall = sim.render(over_vein(sim, float(fracs[tall[-1]])))
    assert f_tall.resolved and f_tall.mask.sum() > 0


def test_the_label_rule_changes_labels_only():
    every = sim_for(2)
    target = ForearmSimulator(sim_for(2).volunteer, ProbeGeometry(), min_lumen_mm=NEEDLE_21G_MM)
    fracs, heights = _heights_under_pressure(target)
    between = np.nonzero((heights >= every.label_lumen_mm) & (heights < target.label_lumen_mm))[0]
    assert between.size  # lumens 0.54-0.8 mm tall: labeled by the old rule only
    for i in (int(between[0]), int(np.argmax(heights))):
        state = over_vein(target, float(fracs[i]))
        a, b = every.render(state), target.render(state)
        assert np.array_equal(a.image, b.image)
        if heights[i] >= target.label_lumen_mm:
            assert np.array_equal(a.mask, b.mask) and a.mask.any()
        else:
            assert a.mask.any() and not b.mask.any() and b.vein is not None

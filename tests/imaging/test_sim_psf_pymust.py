"""Cross-check of the simulator's lateral PSF against pymust (a port of the MUST toolbox)."""

from __future__ import annotations

import numpy as np
import pytest

from app.imaging.simulator import ProbeGeometry

pymust = pytest.importorskip("pymust")


def _fwhm_mm(profile: np.ndarray, x_m: np.ndarray) -> float:
    a = profile / profile.max()
    return float(np.count_nonzero(a >= 0.5) * (x_m[1] - x_m[0]) * 1e3)


@pytest.mark.parametrize("depth_mm", [4.0, 8.0, 12.0, 16.0, 20.0, 24.0])
def test_lateral_psf_matches_pymust(depth_mm):
    """Pulse-echo = fixed-focus transmit field x receive field focused at the depth."""
    p = ProbeGeometry()
    param = pymust.utils.Param()
    param.fc = p.center_frequency_mhz * 1e6
    param.pitch = p.pitch_mm * 1e-3
    param.width = 0.9 * param.pitch
    param.Nelements = int(round(p.receive_aperture_mm / p.pitch_mm))
    param.bandwidth = p.fractional_bandwidth * 100
    param.c = 1540.0
    x = np.linspace(-4e-3, 4e-3, 401)
    z = np.full_like(x, depth_mm * 1e-3)
    tx = np.asarray(pymust.pfield(x, None, z, pymust.txdelay(0.0, p.focus_mm * 1e-3, param), param)[0]).ravel()
    rx = np.asarray(pymust.pfield(x, None, z, pymust.txdelay(0.0, depth_mm * 1e-3, param), param)[0]).ravel()
    reference = _fwhm_mm(tx * rx, x)
    ours = 2.355 * p.lateral_sigma_mm(depth_mm)
    assert ours == pytest.approx(reference, rel=0.2), (
        f"depth {depth_mm} mm: ours {ours:.3f} mm, pymust {reference:.3f} mm"
    )

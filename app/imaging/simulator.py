"""Forearm B-mode ultrasound simulator: 70x70 uint8 frames with ground-truth vein masks.

Physics, kept fast enough for the live path (>= 300 frames/s on one core):

* **Complex baseband (IQ).** Random complex scatterers (unit variance, amplitude per
  tissue) plus coherent specular interfaces are convolved with a separable Gaussian
  point-spread function; the 7.5 MHz carrier is never sampled. The axial width follows
  the pulse-echo bandwidth, the lateral width the receive aperture (0.3 mm pitch) and the
  focus; it widens away from the focus. ``|IQ|`` is the envelope: fully developed
  (Rayleigh) speckle where scatterers are dense.
* **Attenuation and TGC.** Two-way attenuation integrated along each beam from a
  per-sample map (tissue ~0.5-0.9 dB/cm/MHz, blood 0.18, bone a shadow); the TGC assumes
  a nominal coefficient, so compensation is close but not exact. Low attenuation in the
  lumen is what produces the posterior acoustic enhancement under vessels.
* **Log compression** to uint8 with the volunteer's gain and dynamic range, after an
  electronic noise floor.
* **Pressure.** The probe indentation compresses the tissue above the bone, flattens the
  vein (aspect ratio and area decrease) until it collapses (empty mask; a lumen lower than
  the probe resolves is drawn but not labeled); the artery keeps
  its (pulsating) size. Where the flat probe does not reach the curved arm through the
  gel, the beam meets air: the column goes black apart from lens reverberations.
* **Needle.** An in-plane needle is a bright specular line with a reverberation tail.

Per volunteer the tissue maps, PSF kernels and TGC error are computed once
(:class:`ForearmSimulator`); per frame only the geometry-dependent steps run. A frame is
deterministic from ``(volunteer.seed, volunteer.index, state)``.

Image coordinates: row 0 at the probe face, ``x_mm`` lateral from the image centre
(column 0 at ``-width/2``), ``z_mm`` depth below the probe face. Pixel centre
``(col, row)`` lies at ``x = (col + 0.5) * dx - width/2``, ``z = (row + 0.5) * dz``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from app.errors import ConfigError
from app.imaging.anatomy import BLOOD_ATTENUATION_DB_CM_MHZ, TissueGrid, Volunteer, tissue_maps
from app.paths import resource

#: Speed of sound assumed by the scanner, m/s.
SOUND_SPEED_M_S = 1540.0


@dataclass(frozen=True, slots=True)
class ProbeGeometry:
    """The linear probe and the image it delivers (ST-1C-like: 7.5 MHz, 48 x 0.3 mm).

    Lengths in mm, frequency in MHz. ``fractional_bandwidth`` is the -6 dB pulse-echo
    bandwidth over the centre frequency.
    """

    rows: int = 70
    cols: int = 70
    width_mm: float = 14.4  # 48 elements x 0.3 mm pitch
    depth_mm: float = 24.0
    center_frequency_mhz: float = 7.5
    pitch_mm: float = 0.3
    elements: int = 48
    focus_mm: float = 12.0
    receive_aperture_mm: float = 4.8  # 16 active elements
    fractional_bandwidth: float = 0.45
    axial_oversample: int = 3  # simulation samples per image row
    lateral_sample_mm: float = 0.15  # two simulation columns per element

    def __post_init__(self) -> None:
        for name in ("width_mm", "depth_mm", "center_frequency_mhz", "pitch_mm", "focus_mm", "receive_aperture_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"probe {name} must be a positive number, got {value!r}")
        if self.rows < 8 or self.cols < 8 or self.axial_oversample < 1:
            raise ValueError(f"probe image {self.rows}x{self.cols} (oversample {self.axial_oversample}) is too small")
        if not 0.1 <= self.fractional_bandwidth <= 1.5:
            raise ValueError(f"fractional bandwidth {self.fractional_bandwidth} is outside 0.1-1.5")

    @property
    def dx_mm(self) -> float:
        """Lateral pixel size, mm."""
        return self.width_mm / self.cols

    @property
    def dz_mm(self) -> float:
        """Axial pixel size, mm."""
        return self.depth_mm / self.rows

    @property
    def wavelength_mm(self) -> float:
        """Wavelength at the centre frequency, mm (0.205 mm at 7.5 MHz)."""
        return SOUND_SPEED_M_S / (self.center_frequency_mhz * 1e6) * 1e3

    @property
    def axial_sigma_mm(self) -> float:
        """Standard deviation of the Gaussian axial PSF envelope, mm.

        A Gaussian pulse with -6 dB full bandwidth ``B f0`` has spectral sigma
        ``B f0 / 2.355`` and temporal sigma ``1 / (2 pi sigma_f)``; depth is ``c t / 2``.
        """
        sigma_f_hz = self.fractional_bandwidth * self.center_frequency_mhz * 1e6 / 2.355
        sigma_t_s = 1.0 / (2 * math.pi * sigma_f_hz)
        return SOUND_SPEED_M_S * sigma_t_s / 2 * 1e3

    @property
    def resolvable_lumen_mm(self) -> float:
        """Smallest lumen height (mm) the image can show as a dark gap between its walls.

        One image row must fit inside the lumen beyond the blur of both walls: the row
        pitch plus the axial FWHM (0.34 + 0.20 = 0.54 mm for the ST-1C at 70 rows).
        """
        return self.dz_mm + 2.355 * self.axial_sigma_mm

    def lateral_sigma_mm(self, depth_mm: float | np.ndarray) -> float | np.ndarray:
        """Lateral sigma of the pulse-echo amplitude PSF at ``depth_mm``, mm.

        Transmit focused at ``focus_mm``, receive dynamically focused at every depth,
        both with ``receive_aperture_mm``; the pulse-echo beam is their product, so for
        Gaussian beams ``1/s^2 = 1/s_tx^2 + 1/s_rx^2``. One-way FWHM: receive
        ``1.3 lambda z / D`` (floored by the element size in the near field), transmit
        ``1.3 lambda z_f / D`` widened by the geometric cone away from the focus.
        Calibrated against, and tested with, ``pymust.pfield`` (within 20 % from 2 to
        24 mm).
        """
        z = np.asarray(depth_mm, dtype=float)
        lam, d, zf = self.wavelength_mm, self.receive_aperture_mm, self.focus_mm
        rx = np.hypot(1.3 * lam * np.maximum(z, 0.0) / d, 0.15)
        cone = np.where(z < zf, 0.8, 0.65) * d * np.abs(z - zf) / zf
        tx = np.hypot(1.3 * lam * zf / d, cone)
        fwhm = 1.0 / np.sqrt(1.0 / tx**2 + 1.0 / rx**2)
        out = fwhm / 2.355
        return float(out) if out.ndim == 0 else out

    def pixel_to_mm(self, col: float, row: float) -> tuple[float, float]:
        """Pixel (col, row) -> image (x_mm, z_mm)."""
        return (col + 0.5) * self.dx_mm - self.width_mm / 2, (row + 0.5) * self.dz_mm

    def mm_to_pixel(self, x_mm: float, z_mm: float) -> tuple[float, float]:
        """Image (x_mm, z_mm) -> pixel (col, row), fractional."""
        return (x_mm + self.width_mm / 2) / self.dx_mm - 0.5, z_mm / self.dz_mm - 0.5

    @classmethod
    def load(cls, path: str | None = None) -> ProbeGeometry:
        """The image geometry of ``resources/probe.toml`` (the probe calibration), else defaults.

        Reads ``[image]`` ``width_px``, ``height_px``, ``width_mm``, ``height_mm``; the
        acoustic parameters keep their defaults unless ``[acoustics]`` names them.

        Raises
        ------
        ConfigError
            If the file exists but its values are invalid (or an explicit ``path`` is missing).
        """
        from app.config import read_toml

        p = resource("probe.toml") if path is None else path
        try:
            raw = read_toml(p)
        except ConfigError:
            if path is not None:
                raise
            return cls()
        image = raw.get("image", {})
        acoustics = raw.get("acoustics", {})
        if not isinstance(image, dict) or not isinstance(acoustics, dict):
            raise ConfigError("[image] and [acoustics] must be tables", p)
        renames = {"width_px": "cols", "height_px": "rows", "width_mm": "width_mm", "height_mm": "depth_mm"}
        kwargs = {new: image[old] for old, new in renames.items() if old in image}
        kwargs.update({k: v for k, v in acoustics.items() if k in cls.__dataclass_fields__})
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"probe geometry: {exc}", p) from None


@dataclass(frozen=True, slots=True)
class ProbePose:
    """Where the probe is on the arm.

    Attributes
    ----------
    indentation_mm : float
        Probe face below the arm's crest, mm; > 0 presses into the arm, < 0 is an air
        gap (bridged by gel up to ``ScanState.gel_mm``).
    lateral_mm : float
        Image centre across the arm from its crest, mm.
    along_mm : float
        Position along the arm (vein axis), mm.
    yaw_deg : float
        Rotation of the image plane away from the vein's cross-section, degrees.
    """

    indentation_mm: float = 1.0
    lateral_mm: float = 0.0
    along_mm: float = 0.0
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("indentation_mm", "lateral_mm", "along_mm", "yaw_deg"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"probe pose {name} must be finite, got {getattr(self, name)!r}")
        if abs(self.yaw_deg) > 75.0:
            raise ValueError(
                f"probe yaw {self.yaw_deg:.1f} deg is outside +-75 deg (the image would be a long section)"
            )
        if self.indentation_mm > 15.0:
            raise ValueError(f"probe indentation {self.indentation_mm:.1f} mm exceeds 15 mm")


@dataclass(frozen=True, slots=True)
class Needle:
    """A straight needle near the image slice, in image mm.

    Coordinates are ``(x, z, y)``: lateral, depth below the probe face, and elevation
    (out of the image plane). The slice has a finite thickness (~1.5 mm), so an in-plane
    needle shows as a bright line and a needle crossing the plane — VeniBot's: it travels
    along the vein, perpendicular to the cross-section — as a bright dot where its shaft
    crosses the slice, each with a reverberation tail below.

    Attributes
    ----------
    tip_mm : (x, z, y)
    direction : (dx, dz, dy)
        Unit vector from the tip back towards the hub.
    diameter_mm : float
        Outer diameter (0.8 mm = 21 G).
    length_mm : float
        Shaft length drawn behind the tip.
    """

    tip_mm: tuple[float, float, float]
    direction: tuple[float, float, float]
    diameter_mm: float = 0.8
    length_mm: float = 60.0

    def __post_init__(self) -> None:
        values = (*self.tip_mm, *self.direction, self.diameter_mm, self.length_mm)
        if len(self.tip_mm) != 3 or len(self.direction) != 3 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"needle tip {self.tip_mm} and direction {self.direction} must be finite 3-vectors")
        if abs(math.sqrt(sum(d * d for d in self.direction)) - 1.0) > 1e-3:
            raise ValueError(f"needle direction {self.direction} must be a unit vector")
        if not 0.1 <= self.diameter_mm <= 3.0 or not 0 < self.length_mm <= 200:
            raise ValueError(f"needle diameter {self.diameter_mm} mm / length {self.length_mm} mm out of range")

    @classmethod
    def in_plane(cls, tip_x_mm: float, tip_z_mm: float, angle_deg: float = 17.0, from_left: bool = True) -> Needle:
        """A needle in the image plane whose shaft rises at ``angle_deg`` towards the left (or right)."""
        a = math.radians(angle_deg)
        ux = -math.cos(a) if from_left else math.cos(a)
        return cls(tip_mm=(tip_x_mm, tip_z_mm, 0.0), direction=(ux, -math.sin(a), 0.0))

    @classmethod
    def crossing(cls, x_mm: float, z_mm: float, advance_mm: float, angle_deg: float = 17.0) -> Needle:
        """A needle travelling along the elevation axis at ``angle_deg`` below horizontal.

        It crosses the image plane at ``(x_mm, z_mm)`` once its tip has advanced
        ``advance_mm`` past the plane (negative: the tip is still in front of it).
        """
        a = math.radians(angle_deg)
        tip = (x_mm, z_mm + advance_mm * math.sin(a), advance_mm * math.cos(a))
        return cls(tip_mm=tip, direction=(0.0, -math.sin(a), -math.cos(a)))


@dataclass(frozen=True, slots=True)
class ScanState:
    """Everything that changes from frame to frame.

    ``frame_index`` seeds the per-frame speckle decorrelation (``decorrelation`` is the
    fraction of fresh scatterer signal, 0 = frozen tissue); ``time_s`` drives the
    arterial pulse; ``gel_mm`` is the largest gap the coupling gel bridges;
    ``gain_offset_db`` adds to the volunteer's gain (operator drift).
    """

    pose: ProbePose = field(default_factory=ProbePose)
    frame_index: int = 0
    time_s: float = 0.0
    gel_mm: float = 0.6
    gain_offset_db: float = 0.0
    decorrelation: float = 0.2
    needle: Needle | None = None

    def __post_init__(self) -> None:
        if self.frame_index < 0:
            raise ValueError(f"frame index must be >= 0, got {self.frame_index}")
        for name in ("time_s", "gel_mm", "gain_offset_db", "decorrelation"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"scan state {name} must be finite, got {getattr(self, name)!r}")
        if not 0.0 <= self.decorrelation <= 1.0 or self.gel_mm < 0:
            raise ValueError(f"decorrelation {self.decorrelation} must be in 0-1 and gel {self.gel_mm} mm >= 0")


@dataclass(frozen=True, slots=True)
class VesselGeometry:
    """A vessel lumen in the image, as an axis-aligned ellipse (pixels: col, row)."""

    center_px: tuple[float, float]
    half_width_px: float
    half_height_px: float
    center_mm: tuple[float, float]  # image (x, z)
    half_width_mm: float
    half_height_mm: float
    #: Small departures from the ellipse: (eps2, phase2, eps3, phase3) of the radial
    #: harmonics ``1 + eps2 cos(2 t + phase2) + eps3 cos(3 t + phase3)``; they leave the
    #: centroid where it is.
    lobes: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @property
    def aspect_ratio(self) -> float:
        """Height over width of the underlying ellipse (1 = round, -> 0 when flattened)."""
        return self.half_height_mm / self.half_width_mm

    @property
    def area_mm2(self) -> float:
        e2, _, e3, _ = self.lobes
        return math.pi * self.half_width_mm * self.half_height_mm * (1.0 + 0.5 * (e2 * e2 + e3 * e3))

    def radial_scale(self, theta: np.ndarray) -> np.ndarray:
        """Boundary radius (in ellipse-normalised units) at parametric angle ``theta``."""
        e2, p2, e3, p3 = self.lobes
        if e2 == 0.0 and e3 == 0.0:
            return np.ones_like(theta)
        return 1.0 + e2 * np.cos(2 * theta + p2) + e3 * np.cos(3 * theta + p3)


@dataclass(frozen=True, slots=True)
class SimFrame:
    """One simulated frame and its ground truth.

    Attributes
    ----------
    image : (70, 70) uint8
    mask : (70, 70) uint8 in {0, 1}
        Visible vein lumen (empty when collapsed, thinner than the probe resolves, or
        out of contact).
    centroid_px : (x, y) | None
        Mean (col, row) of the mask pixels, as the paper defines the vein centre.
    vein : VesselGeometry | None
        The lumen ellipse (``None`` when collapsed).
    artery_mask : (70, 70) uint8
        Artery lumen (never part of ``mask``).
    contact_fraction : float
        Fraction of image columns with any acoustic coupling (0: all black).
    vein_indentation_mm : float
        Probe indentation of the tissue above the vein, mm.
    collapsed : bool
        The walls touch (``vein`` is ``None``).
    resolved : bool
        The lumen is tall enough to be labeled (``ForearmSimulator.label_lumen_mm``);
        a thinner open lumen is drawn yet not labeled.
    """

    image: np.ndarray
    mask: np.ndarray
    centroid_px: tuple[float, float] | None
    vein: VesselGeometry | None
    artery_mask: np.ndarray
    contact_fraction: float
    vein_indentation_mm: float
    collapsed: bool
    resolved: bool = True


#: Lumen narrower than this (axial half-height, mm) counts as collapsed.
COLLAPSED_HALF_HEIGHT_MM = 0.12
#: Width over which the coupling goes from none to full as the gel gap closes, mm.
COUPLING_RAMP_MM = 0.15
#: The lumen is labeled where the coupling (amplitude factor) reaches this: at 0.2 (-14 dB)
#: the tissue around it is still far above the noise floor and the lumen plainly visible.
LABEL_MIN_COUPLING = 0.2
#: Elevational decorrelation length of the speckle when moving along the arm, mm.
ELEVATION_DECORRELATION_MM = 1.5
#: Sigma of the elevation (slice thickness) beam profile, mm (~1.4 mm FWHM).
ELEVATION_SIGMA_MM = 0.6
#: Lateral half-extent of the per-volunteer tissue maps, mm.
ARM_HALF_EXTENT_MM = 30.0


#: Depth bands of the lateral PSF, fresh-noise fields in the bank and their spare margin.
_LATERAL_BANDS = 8
_BANK_SIZE = 8
_BANK_PAD = 32


@dataclass(frozen=True, slots=True)
class _Geometry:
    """Tissue sampled through one pose (simulation grid, rows = depth)."""

    tissue_iq: np.ndarray  # complex64, echo x scatterers
    specular_iq: np.ndarray  # complex64
    echo: np.ndarray  # float32
    attenuation: np.ndarray  # float32, dB/(cm MHz)
    coupling: np.ndarray | None  # float32 (1, nx), None = full contact


def _gaussian_kernel(sigma_samples: float) -> np.ndarray:
    half = max(1, int(math.ceil(3.0 * sigma_samples)))
    t = np.arange(-half, half + 1, dtype=np.float64)
    k = np.exp(-0.5 * (t / max(sigma_samples, 1e-3)) ** 2)
    return (k / np.sqrt(np.sum(k**2))).astype(np.float32)  # unit energy: speckle power = echo^2


class ForearmSimulator:
    """B-mode simulator of one volunteer's forearm.

    Parameters
    ----------
    volunteer : Volunteer
    probe : ProbeGeometry, optional
        Defaults to :meth:`ProbeGeometry.load` (``resources/probe.toml`` or built-in).
    min_lumen_mm : float
        Thinnest open lumen (full height, mm) labeled as a vein; never below what the probe
        resolves (``ProbeGeometry.resolvable_lumen_mm``), which the default 0 gives. Only
        the labels depend on it (0.8, a 21G needle, was tried: docs/imaging-simulator.md).

    Examples
    --------
    >>> sim = ForearmSimulator(Volunteer.sample(seed=0, index=3))
    >>> frame = sim.render(ScanState(pose=ProbePose(indentation_mm=1.0, lateral_mm=sim.volunteer.vein_x_mm)))
    >>> frame.image.shape, frame.mask.dtype
    ((70, 70), dtype('uint8'))
    """

    def __init__(self, volunteer: Volunteer, probe: ProbeGeometry | None = None, *, min_lumen_mm: float = 0.0):
        if not (math.isfinite(min_lumen_mm) and min_lumen_mm >= 0):
            raise ValueError(f"min_lumen_mm must be a number >= 0, got {min_lumen_mm!r}")
        self.volunteer = volunteer
        self.probe = probe if probe is not None else ProbeGeometry.load()
        p = self.probe
        #: Thinnest open lumen (full height, mm) that gets a label.
        self.label_lumen_mm = max(p.resolvable_lumen_mm, float(min_lumen_mm))
        self._nz = p.rows * p.axial_oversample
        self._nx = max(p.cols // 2, int(round(p.width_mm / p.lateral_sample_mm)))
        self._dzs = p.depth_mm / self._nz
        self._dxs = p.width_mm / self._nx
        self._zs = (np.arange(self._nz) + 0.5) * self._dzs  # image depth of sim rows, mm
        self._xs = (np.arange(self._nx) + 0.5) * self._dxs - p.width_mm / 2
        self._zp = (np.arange(p.rows) + 0.5) * p.dz_mm  # pixel centres
        self._xp = (np.arange(p.cols) + 0.5) * p.dx_mm - p.width_mm / 2

        # Tissue maps deep enough for the deepest compressed view.
        n_z_t = int(math.ceil((p.depth_mm + 16.0) / self._dzs))
        n_x_t = int(math.ceil(2 * ARM_HALF_EXTENT_MM / self._dxs)) + 1
        self._grid = TissueGrid(dx_mm=self._dxs, dz_mm=self._dzs, x_min_mm=-ARM_HALF_EXTENT_MM, n_x=n_x_t, n_z=n_z_t)
        self._maps = tissue_maps(volunteer, self._grid)
        self._spec_flat = self._maps.specular.ravel()

        self._k_axial = _gaussian_kernel(p.axial_sigma_mm / self._dzs)
        self._one = np.ones(1, np.float32)
        # Lateral PSF per depth band (narrowest at the focus).
        bands = np.linspace(0, self._nz, _LATERAL_BANDS + 1).round().astype(int)
        self._lateral_bands = [
            (int(r0), int(r1), _gaussian_kernel(float(p.lateral_sigma_mm(self._zs[(r0 + r1) // 2])) / self._dxs))
            for r0, r1 in zip(bands[:-1], bands[1:], strict=True)
        ]
        # Per-volunteer products echo x scatterers, stored twice side by side so a column
        # shift needs no modulo; echo and attenuation packed into one complex gather.
        m = self._maps
        self._pa_flat = np.tile(m.echo * m.scatter_a, (1, 2)).ravel()
        self._pb_flat = np.tile(m.echo * m.scatter_b, (1, 2)).ravel()
        self._echo_att_flat = (m.echo + 1j * m.attenuation).astype(np.complex64).ravel()
        self._zs32 = self._zs.astype(np.float32)
        bank_rng = np.random.default_rng([volunteer.seed & 0xFFFFFFFF, volunteer.index & 0xFFFFFFFF, 0xBA4C])
        bank = bank_rng.standard_normal((_BANK_SIZE, self._nz + _BANK_PAD, self._nx + _BANK_PAD, 2), np.float32)
        self._bank = (bank * np.float32(math.sqrt(0.5))).view(np.complex64)[..., 0]
        self._geo_key: tuple | None = None
        self._geo: _Geometry | None = None

        rng = np.random.default_rng([volunteer.seed & 0xFFFFFFFF, volunteer.index & 0xFFFFFFFF, 0x7C6])
        z_cm = self._zs / 10.0
        f0 = p.center_frequency_mhz
        phase = rng.uniform(0, 2 * np.pi, 2)
        tgc_error_db = 1.5 * np.sin(2 * np.pi * self._zs / p.depth_mm * 0.8 + phase[0]) + 0.8 * np.sin(
            2 * np.pi * self._zs / p.depth_mm * 1.9 + phase[1]
        )
        focal_gain_db = 2.0 * np.exp(-0.5 * ((self._zs - p.focus_mm) / 5.0) ** 2)
        self._tgc_db = (2 * f0 * volunteer.tgc_attenuation_db_cm_mhz * z_cm + tgc_error_db + focal_gain_db).astype(
            np.float32
        )[:, None]
        self._att_scale = np.float32(2 * f0 * self._dzs / 10.0)  # two-way dB per (dB/cm/MHz) per sample
        # Lens reverberation seen where the probe faces air: decaying horizontal lines.
        lens_mm = rng.uniform(0.8, 1.3)
        rev = np.zeros(self._nz, np.float32)
        for k in range(1, 5):
            rev += 1.2 * 0.5**k * np.exp(-0.5 * ((self._zs - k * lens_mm) / 0.08) ** 2)
        self._reverb = rev[:, None].astype(np.complex64)
        # Electronic noise, in receive units before the TGC: 3 dB above black at full depth.
        dr = volunteer.dynamic_range_db
        # Grey 0: puts diffuse muscle (echo ~1, mean envelope -1 dB) at ~43 % of the grey
        # scale whatever the dynamic range; the volunteer's gain then shifts it.
        self._floor_db = -1.0 - 0.43 * dr
        self._noise = np.float32(10 ** ((self._floor_db + 3.0 - float(self._tgc_db.max())) / 20))
        self._noise2 = np.float32(self._noise**2)
        self._neg_np_per_att = np.float32(-float(self._att_scale) * math.log(10.0) / 20.0)
        tgc_full = np.repeat(self._tgc_db, self._nx, axis=1).astype(np.float32)
        self._tgc_px = cv2.resize(tgc_full, (p.cols, p.rows), interpolation=cv2.INTER_AREA)
        # Above 15 mm indentation ProbePose refuses; keeping h > 15 mm keeps h - d > 0.
        self._compressible_mm = max(volunteer.bone_depth_mm, 20.0)

    # ----------------------------------------------------------------- geometry
    def skin_sag_mm(self, x_t: np.ndarray) -> np.ndarray:
        """Depth of the undeformed skin below the arm crest at lateral ``x_t`` (inf off the arm)."""
        r = self.volunteer.arm_radius_mm
        inside = np.abs(x_t) < 0.97 * r
        sag = np.full(np.shape(x_t), np.inf)
        xi = np.asarray(x_t)[inside]
        sag[inside] = r - np.sqrt(r * r - xi * xi)
        return sag

    def _tissue_to_image_depth(self, z_t: float, d_mm: float) -> float:
        h = self._compressible_mm
        if d_mm >= 0:
            return z_t * (h - d_mm) / h if z_t < h else z_t - d_mm
        return z_t - d_mm

    def vein_course(self, along_mm: float) -> tuple[float, float, float]:
        """Lateral position, depth and size scale of the vein at ``along_mm`` (arm coordinates)."""
        v = self.volunteer
        ph = (v.seed * 7919 + v.index * 104729) % 1000 / 1000.0 * 2 * np.pi
        x = v.vein_x_mm + v.vein_wander_mm * math.sin(2 * math.pi * along_mm / 60.0 + ph)
        z = v.vein_depth_mm + 0.6 * math.sin(2 * math.pi * along_mm / 45.0 + 2 * ph)
        s = 1.0 + 0.12 * math.sin(2 * math.pi * along_mm / 35.0 + 3 * ph)
        return x, z, s

    def vein_geometry(self, pose: ProbePose) -> tuple[VesselGeometry | None, float]:
        """The vein lumen ellipse in the image for ``pose`` and the indentation above it.

        Returns ``(None, d)`` when the vein has collapsed. Flattening with indentation
        ``d`` (fraction ``f = d / vein_collapse_mm``): half-height ``b0 (1 - f)``,
        half-width ``a0 (1 + 0.6 f)``, so area and aspect ratio both fall monotonically.
        """
        v = self.volunteer
        p = self.probe
        cos_yaw = math.cos(math.radians(pose.yaw_deg))
        x_v, z_v, scale = self.vein_course(pose.along_mm)
        d = float(pose.indentation_mm - self.skin_sag_mm(np.array([x_v]))[0])
        a0 = v.vein_half_width_mm * scale
        b0 = v.vein_half_height_mm * scale
        f = min(max(d / v.vein_collapse_mm, 0.0), 1.0) if d > 0 else 0.0
        h = self._compressible_mm
        comp = (h - d) / h if d > 0 else 1.0
        b = b0 * (1.0 - f) * comp
        a = a0 * (1.0 + 0.6 * f) / cos_yaw
        if b < COLLAPSED_HALF_HEIGHT_MM or not math.isfinite(d):
            return None, d
        z_bottom = self._tissue_to_image_depth(z_v + b0, d)
        zc = z_bottom - b
        xc = (x_v - pose.lateral_mm) / cos_yaw
        col, row = p.mm_to_pixel(xc, zc)
        return (
            VesselGeometry(
                center_px=(col, row),
                half_width_px=a / p.dx_mm,
                half_height_px=b / p.dz_mm,
                center_mm=(xc, zc),
                half_width_mm=a,
                half_height_mm=b,
                lobes=v.vein_lobes,
            ),
            d,
        )

    def artery_geometry(self, pose: ProbePose, time_s: float) -> VesselGeometry | None:
        """The artery lumen (round, pulsating, incompressible), or ``None`` without one."""
        v = self.volunteer
        if not v.artery:
            return None
        p = self.probe
        cos_yaw = math.cos(math.radians(pose.yaw_deg))
        x_a = v.artery_x_mm + 0.4 * math.sin(2 * math.pi * pose.along_mm / 70.0)
        d = float(pose.indentation_mm - self.skin_sag_mm(np.array([x_a]))[0])
        if not math.isfinite(d):
            return None
        beat = (time_s * v.heart_rate_hz) % 1.0
        pulse = math.exp(-0.5 * ((beat - 0.15) / 0.08) ** 2)  # systolic distension
        r = v.artery_radius_mm * (1.0 + 0.08 * pulse)
        zc = self._tissue_to_image_depth(v.artery_depth_mm, d)
        xc = (x_a - pose.lateral_mm) / cos_yaw
        col, row = p.mm_to_pixel(xc, zc)
        return VesselGeometry((col, row), r / cos_yaw / p.dx_mm, r / p.dz_mm, (xc, zc), r / cos_yaw, r)

    # ----------------------------------------------------------------- rendering
    def render(self, state: ScanState | None = None) -> SimFrame:
        """Simulate one frame for ``state`` (default: nominal pose over the vein)."""
        if state is None:
            state = ScanState(pose=ProbePose(lateral_mm=self.volunteer.vein_x_mm))
        v, p = self.volunteer, self.probe
        pose = state.pose
        nz, nx = self._nz, self._nx
        cos_yaw = math.cos(math.radians(pose.yaw_deg))

        geo = self._geometry(pose, state.gel_mm)
        # Speckle: the tissue's own (fixed) scatterers plus a fraction of fresh signal
        # (probe jitter, breathing, electronics), taken from a precomputed bank at a
        # position hashed from the frame index.
        fresh = self._fresh_window(state.frame_index)
        rho = state.decorrelation
        iq = geo.tissue_iq * np.complex64(math.sqrt(1.0 - rho * rho))
        if rho > 0:
            iq += geo.echo * fresh * np.complex64(rho)
        iq += geo.specular_iq
        att = geo.attenuation.copy()

        vein, d_vein = self.vein_geometry(pose)
        artery = self.artery_geometry(pose, state.time_s)
        if vein is not None:
            self._draw_vessel(iq, att, fresh, vein, wall_mm=v.vein_wall_mm, wall_amp=1.4, around=0.06)
        elif math.isfinite(d_vein) and d_vein > 0:
            self._draw_collapsed(iq, pose, d_vein)
        if artery is not None:
            self._draw_vessel(iq, att, fresh, artery, wall_mm=v.artery_wall_mm, wall_amp=2.0, around=0.35)
        if state.needle is not None:
            self._draw_needle(iq, att, state.needle)

        # Coupling fades over the last COUPLING_RAMP_MM of gel gap; the uncoupled part of the face
        # rings (lens reverberation) instead of insonifying tissue.
        if geo.coupling is not None:
            c = geo.coupling
            iq *= c
            iq += self._reverb * (1.0 - c)
            att *= c

        # Two-way attenuation integrated along each beam, applied to the scatterers before
        # the PSF so that the beam's lateral spread carries attenuated signal (a bright
        # streak would appear at contact edges otherwise).
        cum = np.cumsum(att, axis=0)
        cum *= self._neg_np_per_att  # dB -> natural log of the amplitude factor
        iq *= np.exp(cum)

        # PSF: one axial pass, then a lateral pass per depth band (the beam is narrowest
        # at the focus); lateral filtering never mixes rows, so bands need no overlap.
        iq2 = iq.view(np.float32).reshape(nz, nx, 2)
        ax = cv2.sepFilter2D(iq2, -1, self._one, self._k_axial, borderType=cv2.BORDER_REFLECT)
        out = np.empty_like(ax)
        for r0, r1, kern in self._lateral_bands:
            out[r0:r1] = cv2.sepFilter2D(ax[r0:r1], -1, kern, self._one, borderType=cv2.BORDER_REFLECT)
        c = out.view(np.complex64)[..., 0]
        power = c.real * c.real
        power += c.imag * c.imag
        power += self._noise2  # electronic noise floor, before the TGC
        # Log compression; the scan converter's area averaging is linear, so the TGC and
        # gain are added after it, on the 70x70 image.
        level = cv2.resize(np.log10(power), (p.cols, p.rows), interpolation=cv2.INTER_AREA)
        gain = v.gain_db + state.gain_offset_db
        grey = (level * 10.0 + self._tgc_px + (gain - self._floor_db)) * (255.0 / v.dynamic_range_db)
        image = np.clip(grey, 0, 255).astype(np.uint8)

        # Ground truth at pixel resolution: the lumen where the probe couples well enough,
        # when it is at least ``label_lumen_mm`` tall (a thinner one is drawn but, like a
        # collapsed vein, not labeled: its walls' blur fills it).
        bridge_px = (pose.indentation_mm - self.skin_sag_mm(pose.lateral_mm + self._xp * cos_yaw)) + state.gel_mm
        coupled_px = bridge_px > 0.0  # any signal at all
        contact_px = bridge_px >= LABEL_MIN_COUPLING * COUPLING_RAMP_MM  # coupled well enough to delineate the vein
        resolved = vein is not None and 2.0 * vein.half_height_mm >= self.label_lumen_mm
        mask = self._ellipse_mask(vein) & contact_px[None, :] if resolved else np.zeros((p.rows, p.cols), bool)
        amask = self._ellipse_mask(artery) & contact_px[None, :] if artery is not None else np.zeros_like(mask)
        mask &= ~amask
        centroid = None
        if mask.any():
            rows, cols = np.nonzero(mask)
            centroid = (float(cols.mean()), float(rows.mean()))
        return SimFrame(
            image=image,
            mask=mask.astype(np.uint8),
            centroid_px=centroid,
            vein=vein,
            artery_mask=amask.astype(np.uint8),
            contact_fraction=float(coupled_px.mean()),
            vein_indentation_mm=d_vein,
            collapsed=vein is None and math.isfinite(d_vein),
            resolved=resolved,
        )

    def _geometry(self, pose: ProbePose, gel_mm: float) -> _Geometry:
        """Tissue sampled through the pose and the pressure deformation (cached per pose)."""
        key = (pose, gel_mm)
        if self._geo_key == key and self._geo is not None:
            return self._geo
        g = self._grid
        cos_yaw = math.cos(math.radians(pose.yaw_deg))
        # Per column: local indentation; per sample: the undeformed tissue depth.
        x_t = pose.lateral_mm + self._xs * cos_yaw
        d_col = pose.indentation_mm - self.skin_sag_mm(x_t)
        d_col = np.where(np.isfinite(d_col), d_col, -100.0).astype(np.float32)
        d_c = d_col[None, :]
        h = np.float32(self._compressible_mm)
        zs = self._zs32[:, None]
        dpos = np.maximum(d_c, np.float32(0.0))
        z_t = np.where(zs < h - dpos, zs * (h / (h - dpos)), zs + dpos)
        z_t = np.where(d_c >= 0, z_t, zs + d_c)
        gel = z_t < 0
        ri = np.clip(np.rint(z_t * np.float32(1.0 / g.dz_mm)), 0, g.n_z - 1).astype(np.intp)
        ci = np.clip(np.rint((x_t - g.x_min_mm) / g.dx_mm), 0, g.n_x - 1).astype(np.intp)
        # Elevational decorrelation along the arm: blend two scatterer fields, re-drawing
        # each (by a column shift) only while its weight is zero: continuous, aperiodic.
        phi = math.pi / 2 * pose.along_mm / ELEVATION_DECORRELATION_MM
        shift_a = (math.floor((phi + math.pi / 2) / math.pi) * 211) % g.n_x
        shift_b = (math.floor(phi / math.pi) * 173) % g.n_x
        row_base = ri * (2 * g.n_x)  # the echo x scatterer products are stored twice side by side
        tissue = self._pa_flat[row_base + (ci + shift_a)[None, :]] * np.complex64(math.cos(phi))
        tissue += self._pb_flat[row_base + (ci + shift_b)[None, :]] * np.complex64(math.sin(phi))
        flat = ri * g.n_x + ci[None, :]
        packed = self._echo_att_flat[flat]  # echo (real) and attenuation (imag) in one gather
        echo = np.ascontiguousarray(packed.real)
        att = np.ascontiguousarray(packed.imag)
        spec = self._spec_flat[flat]
        tissue[gel] = 0
        spec[gel] = 0
        echo[gel] = 0.0
        att[gel] = 0.0
        coupling = np.clip((d_col + np.float32(gel_mm)) / np.float32(COUPLING_RAMP_MM), 0.0, 1.0)
        geo = _Geometry(
            tissue_iq=tissue,
            specular_iq=spec,
            echo=echo,
            attenuation=att,
            coupling=None if bool((coupling >= 1.0).all()) else coupling[None, :].astype(np.float32),
        )
        self._geo_key, self._geo = key, geo
        return geo

    def _fresh_window(self, frame_index: int) -> np.ndarray:
        """Unit-variance complex noise for ``frame_index``: a window of the precomputed bank."""
        v = self.volunteer
        h = (frame_index * 2654435761 + v.seed * 40503 + v.index * 9973 + 12345) & 0xFFFFFFFF
        h ^= h >> 15
        h = (h * 2246822519) & 0xFFFFFFFF
        h ^= h >> 13
        b = h % self._bank.shape[0]
        r0 = (h >> 4) % _BANK_PAD
        c0 = (h >> 12) % _BANK_PAD
        return self._bank[b, r0 : r0 + self._nz, c0 : c0 + self._nx]

    def _ellipse_mask(self, ves: VesselGeometry) -> np.ndarray:
        xc, zc = ves.center_mm
        u = (self._xp[None, :] - xc) / ves.half_width_mm
        w = (self._zp[:, None] - zc) / ves.half_height_mm
        r = ves.radial_scale(np.arctan2(w, u))
        return u * u + w * w < r * r

    def _bbox(self, xc: float, zc: float, hx: float, hz: float) -> tuple[slice, slice] | None:
        c0 = int(max(0, math.floor((xc - hx + self.probe.width_mm / 2) / self._dxs)))
        c1 = int(min(self._nx, math.ceil((xc + hx + self.probe.width_mm / 2) / self._dxs) + 1))
        r0 = int(max(0, math.floor((zc - hz) / self._dzs)))
        r1 = int(min(self._nz, math.ceil((zc + hz) / self._dzs) + 1))
        if c0 >= c1 or r0 >= r1:
            return None
        return slice(r0, r1), slice(c0, c1)

    def _draw_vessel(self, iq, att, fresh, ves: VesselGeometry, wall_mm: float, wall_amp: float, around: float):
        """Anechoic lumen with low attenuation, and a specular wall brightest top and bottom."""
        xc, zc = ves.center_mm
        a, b = ves.half_width_mm, ves.half_height_mm
        box = self._bbox(xc, zc, a + wall_mm + 0.3, b + wall_mm + 0.3)
        if box is None:
            return
        rs, cs = box
        x = self._xs[cs][None, :] - xc
        z = self._zs[rs][:, None] - zc
        rho = np.sqrt((x / a) ** 2 + (z / b) ** 2)
        edge = ves.radial_scale(np.arctan2(z / b, x / a))
        gx, gz = x / (a * a), z / (b * b)
        grad = np.sqrt(gx * gx + gz * gz) / np.maximum(rho, 1e-6)
        dist = (rho - edge) / np.maximum(grad, 1e-6)  # ~signed distance to the wall, mm
        lumen = rho < edge
        nz_abs = np.abs(gz) / np.maximum(np.sqrt(gx * gx + gz * gz), 1e-9)
        wall = np.exp(-0.5 * ((dist - wall_mm / 2) / (wall_mm / 2.355 + 0.03)) ** 2)
        strength = wall_amp * (around + (1 - around) * nz_abs**2)
        sub = iq[rs, cs]
        sub = np.where(lumen, self.volunteer.lumen_echo * fresh[rs, cs], sub) + (wall * strength).astype(np.float32)
        iq[rs, cs] = sub
        att_sub = att[rs, cs]
        att_sub[lumen] = BLOOD_ATTENUATION_DB_CM_MHZ
        att[rs, cs] = att_sub

    def _draw_collapsed(self, iq, pose: ProbePose, d_mm: float) -> None:
        """A collapsed vein: its two walls touch, one short bright flat line."""
        v = self.volunteer
        x_v, z_v, scale = self.vein_course(pose.along_mm)
        cos_yaw = math.cos(math.radians(pose.yaw_deg))
        xc = (x_v - pose.lateral_mm) / cos_yaw
        zc = self._tissue_to_image_depth(z_v + v.vein_half_height_mm * scale, d_mm)
        a = v.vein_half_width_mm * scale * 1.6 / cos_yaw
        box = self._bbox(xc, zc, a, 0.5)
        if box is None:
            return
        rs, cs = box
        x = self._xs[cs][None, :] - xc
        z = self._zs[rs][:, None] - zc
        line = np.exp(-0.5 * (z / 0.12) ** 2) * np.clip(1.0 - (x / a) ** 2, 0, None)
        iq[rs, cs] += (2.0 * line).astype(np.float32)

    def _draw_needle(self, iq, att, needle: Needle) -> None:
        """Splat the shaft's specular top surface, weighted by the elevation beam profile.

        Below it: a comet-tail reverberation (echoes bouncing inside the metal tube, one
        per diameter) and a partial acoustic shadow.
        """
        step = 0.05
        s = np.arange(0.0, needle.length_mm, step)
        tx, tz, ty = needle.tip_mm
        ux, uz, uy = needle.direction
        y = ty + s * uy
        w = np.exp(-0.5 * (y / ELEVATION_SIGMA_MM) ** 2)
        keep = w > 0.01
        if not keep.any():
            return
        x = tx + s[keep] * ux
        z = tz + s[keep] * uz
        w = w[keep]
        r = needle.diameter_mm / 2
        ci = np.rint((x + self.probe.width_mm / 2) / self._dxs - 0.5).astype(np.intp)
        top = np.rint((z - r) / self._dzs - 0.5).astype(np.intp)
        amp = 8.0 * w  # per 0.05 mm of shaft: an in-plane shaft adds ~24 per sample column
        rev_rows = np.rint(needle.diameter_mm * 1.1 / self._dzs).astype(np.intp)
        idx, val = [], []
        for k in range(6):  # the surface echo, then the comet tail
            ri = top + (k * rev_rows + (1 if k else 0))
            idx.append(ri)
            val.append(amp * 0.5**k)
        self._splat(iq, np.concatenate(idx), np.tile(ci, 6), np.concatenate(val))
        # Partial shadow: the tube reflects most of the energy; count each sample column once.
        sh = np.zeros((self._nz, self._nx), np.float32)
        self._splat(sh, top + 1, ci, w)
        sh = np.minimum(sh, 1.0)
        depth_rows = max(1, int(round(needle.diameter_mm / self._dzs)))
        shadow = np.zeros_like(sh)
        for k in range(depth_rows):
            shadow[k:] += sh[: self._nz - k] if k else sh
        att += 2.5 * np.minimum(shadow, 1.0)

    def _splat(self, target: np.ndarray, rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
        """``target[rows, cols] += values`` with repeats summed, out-of-grid points dropped."""
        ok = (rows >= 0) & (rows < self._nz) & (cols >= 0) & (cols < self._nx)
        flat = rows[ok] * self._nx + cols[ok]
        acc = np.bincount(flat, weights=values[ok], minlength=self._nz * self._nx)
        target += acc.reshape(self._nz, self._nx).astype(np.float32)

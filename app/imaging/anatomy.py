"""Seeded anatomy of a simulated forearm (one "volunteer") for the B-mode simulator.

A :class:`Volunteer` is a small frozen description: layer thicknesses, vein and artery
geometry, tissue echogenicity, attenuation and the scanner settings the operator chose
(gain, dynamic range, TGC error). :func:`tissue_maps` turns it into arrays on a fine
grid in *arm coordinates* (lateral across the arm, depth below the undeformed skin),
computed once per volunteer; the simulator then samples them through the probe pose and
the pressure deformation for every frame.

Arm coordinates: ``x_mm`` across the arm, 0 on the arm's crest (where a flat probe first
touches); ``z_mm`` depth below the undeformed skin surface; ``y_mm`` along the arm (the
vein axis). Everything is deterministic from ``(seed, index)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

#: Tissue classes of the label map (``TissueMaps.tissue``).
GEL, SKIN, FAT, SEPTUM, FASCIA, MUSCLE, BONE = range(7)

#: Attenuation of blood in dB/(cm*MHz); much lower than soft tissue, which is what makes
#: the posterior acoustic enhancement under a vessel appear.
BLOOD_ATTENUATION_DB_CM_MHZ = 0.18


@dataclass(frozen=True, slots=True)
class Volunteer:
    """Anatomy and scanner settings of one simulated volunteer (all lengths in mm).

    Depths are below the undeformed skin; lateral positions are across the arm from its
    crest. Validated in ``__post_init__``; build one with :meth:`sample`.
    """

    seed: int
    index: int
    arm_radius_mm: float  # curvature of the arm surface under a loaded probe (soft tissue conforms)
    skin_mm: float
    fat_mm: float  # subcutaneous fat thickness below the skin; the fascia lies under it
    vein_x_mm: float
    vein_depth_mm: float  # centre depth below the skin at rest
    vein_half_width_mm: float  # lateral semi-axis at rest
    vein_half_height_mm: float  # axial semi-axis at rest
    vein_wall_mm: float
    vein_collapse_mm: float  # probe indentation at which the lumen closes
    vein_wander_mm: float  # amplitude of the vein's lateral course along the arm
    artery: bool
    artery_x_mm: float
    artery_depth_mm: float
    artery_radius_mm: float
    artery_wall_mm: float
    heart_rate_hz: float
    bone_depth_mm: float  # radius/ulna surface; the tissue above it is what compresses
    fat_echo: float  # linear echogenicity, muscle = ``muscle_echo``
    muscle_echo: float
    lumen_echo: float  # blood "smoke"; ~0 = anechoic
    septa_spacing_mm: float
    muscle_angle_deg: float
    fascicle_mm: float  # size of the fascicle bundles seen in cross-section
    attenuation_db_cm_mhz: float  # soft tissue, two-way applied by the simulator
    tgc_attenuation_db_cm_mhz: float  # what the TGC assumes (mostly, not exactly, right)
    gain_db: float
    dynamic_range_db: float
    #: Departure of the vein cross-section from an ellipse (see ``VesselGeometry.lobes``).
    vein_lobes: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"volunteer {self.index}: {name} must be finite, got {value!r}")
        if not 1.0 <= 2 * self.vein_half_width_mm <= 8.0 or not 0.2 <= 2 * self.vein_half_height_mm <= 6.0:
            raise ValueError(
                f"volunteer {self.index}: vein size {2 * self.vein_half_width_mm:.2f} x "
                f"{2 * self.vein_half_height_mm:.2f} mm is outside 1-8 x 0.2-6 mm"
            )
        if not 1.0 <= self.vein_depth_mm <= 20.0:
            raise ValueError(f"volunteer {self.index}: vein depth {self.vein_depth_mm:.2f} mm is outside 1-20 mm")
        if self.vein_depth_mm - self.vein_half_height_mm < self.skin_mm:
            raise ValueError(f"volunteer {self.index}: the vein reaches into the skin ({self.skin_mm:.2f} mm)")
        if len(self.vein_lobes) != 4 or abs(self.vein_lobes[0]) + abs(self.vein_lobes[2]) > 0.3:
            raise ValueError(
                f"volunteer {self.index}: vein lobes {self.vein_lobes} must be 4 values, |eps2|+|eps3| <= 0.3"
            )
        if self.vein_collapse_mm <= 0 or self.dynamic_range_db <= 10 or self.arm_radius_mm < 15:
            raise ValueError(f"volunteer {self.index}: collapse, dynamic range or arm radius out of range")

    @property
    def fascia_depth_mm(self) -> float:
        """Depth of the deep fascia (top of the muscle), below the skin."""
        return self.skin_mm + self.fat_mm

    @classmethod
    def sample(cls, seed: int, index: int) -> Volunteer:
        """Draw volunteer ``index`` of population ``seed`` (deterministic)."""
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(index) & 0xFFFFFFFF, 0x5EED])
        skin = rng.uniform(1.0, 2.0)
        # Most forearm veins are 1-2 mm wide (paper, Sec. IV); a tail up to 4 mm.
        diameter = float(np.clip(rng.lognormal(math.log(2.0), 0.35), 1.0, 4.0))
        half_w = diameter / 2 * rng.uniform(1.0, 1.25)
        half_h = diameter / 2 * rng.uniform(0.7, 0.95)
        depth_lo = max(3.0, skin + half_h + 0.6)
        depth = rng.uniform(depth_lo, max(depth_lo + 0.5, 10.0)) if rng.random() < 0.85 else rng.uniform(8.0, 12.0)
        fat = depth + half_h + rng.uniform(0.8, 3.5) - skin
        artery = bool(rng.random() < 0.45)
        side = 1.0 if rng.random() < 0.5 else -1.0
        artery_r = rng.uniform(0.9, 1.6)
        artery_depth = rng.uniform(max(depth + 1.0, skin + fat - 1.0), min(skin + fat + 5.0, 17.0))
        bone = rng.uniform(max(skin + fat + 8.0, 19.0), 34.0)
        tgc = 0.8
        return cls(
            seed=int(seed),
            index=int(index),
            arm_radius_mm=rng.uniform(60.0, 120.0),
            skin_mm=skin,
            fat_mm=fat,
            vein_x_mm=rng.uniform(-5.0, 5.0),
            vein_depth_mm=depth,
            vein_half_width_mm=half_w,
            vein_half_height_mm=half_h,
            vein_wall_mm=rng.uniform(0.15, 0.3),
            vein_collapse_mm=rng.uniform(1.8, 4.5),
            vein_wander_mm=rng.uniform(0.5, 3.0),
            artery=artery,
            artery_x_mm=float(np.clip(rng.uniform(-5.0, 5.0) + side * rng.uniform(3.5, 6.0), -6.5, 6.5)),
            artery_depth_mm=artery_depth,
            artery_radius_mm=artery_r,
            artery_wall_mm=rng.uniform(0.45, 0.75),
            heart_rate_hz=rng.uniform(0.9, 1.5),
            bone_depth_mm=bone,
            fat_echo=rng.uniform(0.25, 0.45),
            muscle_echo=rng.uniform(0.8, 1.2),
            lumen_echo=rng.uniform(0.01, 0.05),
            septa_spacing_mm=rng.uniform(2.0, 4.0),
            muscle_angle_deg=rng.uniform(-20.0, 20.0),
            attenuation_db_cm_mhz=rng.uniform(0.6, 1.0),
            tgc_attenuation_db_cm_mhz=tgc,
            gain_db=rng.normal(0.0, 2.5),
            dynamic_range_db=rng.uniform(45.0, 60.0),
            vein_lobes=(
                float(rng.uniform(0.0, 0.08)),
                float(rng.uniform(0, 2 * np.pi)),
                float(rng.uniform(0.0, 0.06)),
                float(rng.uniform(0, 2 * np.pi)),
            ),
            fascicle_mm=rng.uniform(1.2, 2.5),  # drawn last: earlier draws stay as they were
        )

    def flattened_deep(self) -> Volunteer:
        """This volunteer's "flat-deep" variant (:data:`POPULATIONS`): a flat vein low in the fat, dim.

        The hard case for the network: a lumen only two or three pixel rows tall, 7-12 mm
        deep just above the fascia, under a low gain, so it looks like the fat's dark
        speckle. Drawn from its own generator: the standard draws are untouched.
        """
        rng = np.random.default_rng([self.seed & 0xFFFFFFFF, self.index & 0xFFFFFFFF, 0xF1A7])
        half_w = self.vein_half_width_mm
        half_h = max(half_w * rng.uniform(0.35, 0.6), 0.3)
        depth = rng.uniform(max(7.0, self.skin_mm + half_h + 0.6), 12.0)
        fat = depth + half_h + rng.uniform(0.4, 2.0) - self.skin_mm
        bone = max(self.bone_depth_mm, self.skin_mm + fat + 8.0)
        return replace(
            self,
            vein_depth_mm=depth,
            vein_half_height_mm=half_h,
            fat_mm=fat,
            bone_depth_mm=bone,
            artery_depth_mm=float(np.clip(self.artery_depth_mm, depth + 1.0, bone - 2.0)),
            gain_db=float(rng.normal(-3.0, 1.5)),
            septa_spacing_mm=float(rng.uniform(2.0, 3.0)),
        )

    def with_vein(self, diameter_mm: float | None = None, depth_mm: float | None = None) -> Volunteer:
        """A copy with another vein size/depth (the fat layer follows so the vein stays in it)."""
        half_w, half_h, depth = self.vein_half_width_mm, self.vein_half_height_mm, self.vein_depth_mm
        if diameter_mm is not None:
            ratio = half_h / half_w
            half_w = diameter_mm / 2
            half_h = half_w * ratio
        if depth_mm is not None:
            depth = depth_mm
        fat = max(self.fat_mm, depth + half_h + 0.8 - self.skin_mm)
        return replace(self, vein_half_width_mm=half_w, vein_half_height_mm=half_h, vein_depth_mm=depth, fat_mm=fat)


#: Populations ``venibot dataset simulate --population`` draws volunteers from: name ->
#: ``(seed, index) -> Volunteer``. "forearm" is :meth:`Volunteer.sample`; "flat-deep" its
#: :meth:`Volunteer.flattened_deep` variant, for training on the hardest veins.
POPULATIONS = {
    "forearm": Volunteer.sample,
    "flat-deep": lambda seed, index: Volunteer.sample(seed, index).flattened_deep(),
}


@dataclass(frozen=True, slots=True)
class TissueGrid:
    """Sampling of the arm-coordinate maps: lateral ``x_min_mm + j*dx_mm``, depth ``i*dz_mm``."""

    dx_mm: float
    dz_mm: float
    x_min_mm: float
    n_x: int
    n_z: int


@dataclass(frozen=True, slots=True)
class TissueMaps:
    """Per-volunteer maps in arm coordinates, shape ``(n_z, n_x)``, computed once.

    Attributes
    ----------
    echo : float32
        Diffuse scattering amplitude (linear; muscle ~1).
    specular : complex64
        Coherent reflection of interfaces (skin entry, fascia, septa, bone).
    attenuation : float32
        dB/(cm*MHz), one-way.
    tissue : uint8
        Tissue class label (``GEL``..``BONE``).
    scatter_a, scatter_b : complex64
        Two independent unit-variance complex scatterer fields; the simulator blends them
        as the probe moves along the arm (elevational decorrelation).
    """

    grid: TissueGrid
    echo: np.ndarray
    specular: np.ndarray
    attenuation: np.ndarray
    tissue: np.ndarray
    scatter_a: np.ndarray
    scatter_b: np.ndarray


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: tuple[float, float]) -> np.ndarray:
    """Zero-mean unit-std Gaussian-smoothed noise, ``sigma_px`` = (rows, cols)."""
    field = rng.standard_normal(shape).astype(np.float32)
    field = cv2.GaussianBlur(field, (0, 0), sigmaX=max(sigma_px[1], 0.3), sigmaY=max(sigma_px[0], 0.3))
    field -= field.mean()
    return field / max(float(field.std()), 1e-6)


def _wavy(rng: np.random.Generator, x_mm: np.ndarray, amplitude_mm: float, period_mm: float) -> np.ndarray:
    """A smooth random undulation of an interface, in mm."""
    phase = rng.uniform(0, 2 * np.pi, 2)
    return amplitude_mm * (
        0.7 * np.sin(2 * np.pi * x_mm / period_mm + phase[0]) + 0.3 * np.sin(4.3 * np.pi * x_mm / period_mm + phase[1])
    )


def tissue_maps(volunteer: Volunteer, grid: TissueGrid) -> TissueMaps:
    """Build the arm-coordinate tissue maps of ``volunteer`` on ``grid`` (deterministic).

    The vein and the artery are *not* in these maps: they deform with pressure and
    pulse, so the simulator draws them per frame in image coordinates.
    """
    v = volunteer
    rng = np.random.default_rng([v.seed & 0xFFFFFFFF, v.index & 0xFFFFFFFF, 0x715])
    x = (v_x := grid.x_min_mm + grid.dx_mm * np.arange(grid.n_x, dtype=np.float64))
    z = grid.dz_mm * np.arange(grid.n_z, dtype=np.float64)
    zz = z[:, None]
    shape = (grid.n_z, grid.n_x)
    px_per_mm = (1.0 / grid.dz_mm, 1.0 / grid.dx_mm)

    skin_bottom = v.skin_mm + _wavy(rng, x, 0.12, 9.0)
    fascia = v.fascia_depth_mm + _wavy(rng, x, 0.5, 14.0)
    bone = v.bone_depth_mm + (v_x / (2.2 * v.arm_radius_mm)) ** 2 * 20.0 + _wavy(rng, x, 0.6, 25.0)

    tissue = np.full(shape, MUSCLE, np.uint8)
    tissue[zz < skin_bottom[None, :]] = SKIN
    fat_zone = (zz >= skin_bottom[None, :]) & (zz < fascia[None, :])
    tissue[fat_zone] = FAT

    echo = np.empty(shape, np.float32)
    # Dermis: bright, fine texture.
    echo[:] = 3.2 * np.exp(0.25 * _smooth_noise(rng, shape, (0.3 * px_per_mm[0], 0.6 * px_per_mm[1])))

    # Fat: hypoechoic lobules separated by echogenic septa (a flattened Voronoi tiling).
    n_seeds = int(np.ptp(x) * (v.fascia_depth_mm + 2) / (v.septa_spacing_mm * v.septa_spacing_mm * 0.45)) + 8
    seeds = np.column_stack([rng.uniform(x[0], x[-1], n_seeds), rng.uniform(0, v.fascia_depth_mm + 2, n_seeds) * 2.2])
    fz, fx = np.nonzero(fat_zone)
    pts = np.column_stack([x[fx], z[fz] * 2.2])
    dist, idx = cKDTree(seeds).query(pts, k=2)
    edge = (dist[:, 1] - dist[:, 0]) * 0.5
    lobule_gain = rng.uniform(0.8, 1.2, n_seeds)
    fat_echo = v.fat_echo * lobule_gain[idx[:, 0]]
    septum = edge < 0.07
    fat_echo = np.where(septum, 1.4 * v.muscle_echo, fat_echo)
    echo[fz, fx] = fat_echo
    tissue[fz[septum], fx[septum]] = SEPTUM

    # Muscle in transverse section: fascicle bundles cut across (polygonal cells, each a
    # little brighter or darker) bounded by bright perimysium, over an oriented texture
    # (pennation) with a few brighter fibro-adipose streaks.
    muscle = tissue == MUSCLE
    tex = _smooth_noise(rng, shape, (0.3 * px_per_mm[0], 1.0 * px_per_mm[1]))
    angle = v.muscle_angle_deg
    centre = (grid.n_x / 2.0, grid.n_z / 2.0)
    rot = cv2.getRotationMatrix2D(centre, angle, 1.0)
    tex = cv2.warpAffine(tex, rot, (grid.n_x, grid.n_z), borderMode=cv2.BORDER_REFLECT)
    mus = v.muscle_echo * np.exp(0.3 * tex)
    mus = np.where(tex > 1.5, mus * 1.6, mus)
    mz, mx = np.nonzero(muscle)
    z_top = float(z[mz].min()) if mz.size else 0.0
    area = np.ptp(x) * (z[-1] - z_top)
    n_cells = int(area / (v.fascicle_mm * v.fascicle_mm)) + 8
    cells = np.column_stack([rng.uniform(x[0], x[-1], n_cells), rng.uniform(z_top, z[-1], n_cells) * 1.3])
    mdist, midx = cKDTree(cells).query(np.column_stack([x[mx], z[mz] * 1.3]), k=2)
    bundle_gain = rng.uniform(0.7, 1.25, n_cells)[midx[:, 0]]
    perimysium = (mdist[:, 1] - mdist[:, 0]) * 0.5 < 0.06
    echo[mz, mx] = mus[mz, mx] * np.where(perimysium, 2.0, bundle_gain)

    # Specular (coherent) interfaces. A slowly varying phase keeps them continuous but
    # not perfectly uniform, as real interfaces look.
    phase = np.exp(1j * 2 * np.pi * _smooth_noise(rng, (1, grid.n_x), (1, 1.5 * px_per_mm[1])) * 0.25)
    specular = np.zeros(shape, np.complex64)

    def line(depth_mm: np.ndarray, amplitude: float, thickness_mm: float) -> None:
        w = np.exp(-0.5 * ((zz - depth_mm[None, :]) / (thickness_mm / 2.355)) ** 2)
        specular[:] += (amplitude * w * phase).astype(np.complex64)

    line(np.full_like(x, 0.12), 5.0, 0.25)  # skin entry echo
    line(skin_bottom, 1.3, 0.3)  # dermis / fat
    line(fascia, 2.8, 0.35)  # deep fascia
    deep_fascia = fascia + 0.55 * (bone - fascia) + _wavy(rng, x, 0.8, 11.0)
    line(deep_fascia, 1.4, 0.3)  # intermuscular septum
    line(bone, 7.0, 0.4)  # cortical bone surface

    sep = np.zeros(shape, np.float32)
    sep[fz[septum], fx[septum]] = 1.0
    specular += (0.8 * sep * phase).astype(np.complex64)

    attenuation = np.full(shape, v.attenuation_db_cm_mhz, np.float32)
    attenuation[tissue == FAT] = v.attenuation_db_cm_mhz * 0.85
    below_bone = zz > bone[None, :] + 0.2
    tissue[below_bone] = BONE
    attenuation[below_bone] = 25.0  # bone: the acoustic shadow
    echo[below_bone] *= 0.3

    scatter = rng.standard_normal((2, grid.n_z, grid.n_x, 2), dtype=np.float32) * np.float32(math.sqrt(0.5))
    scatter_c = (scatter[..., 0] + 1j * scatter[..., 1]).astype(np.complex64)
    return TissueMaps(
        grid=grid,
        echo=echo,
        specular=specular,
        attenuation=attenuation,
        tissue=tissue,
        scatter_a=scatter_c[0],
        scatter_b=scatter_c[1],
    )

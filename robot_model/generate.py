"""Generate the VeniBot URDF and its meshes: ``python robot_model/generate.py``.

The joint limits, velocities and efforts are read from ``resources/axes.toml`` and the
``us_image`` pose from ``resources/probe.toml``, so the URDF agrees with them by
construction (a test regenerates it and compares with the committed files). Meshes are
small binary STL files built from boxes and cylinders with numpy. The output is
deterministic: the same inputs give byte-identical files.

Geometry (all lengths in mm here, written in metres into the URDF) is described in
``robot_model/README.md``; the numbers below are the design parameters.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:  # allow `python robot_model/generate.py` without installing
    sys.path.insert(0, str(HERE.parent))

from app.config import AxesConfig, load_axes_config  # noqa: E402
from app.kinematics.probe import ProbeCalibration, load_probe_calibration  # noqa: E402

#: Name of the package in ``package://`` mesh URIs (the folder holding this file).
PACKAGE = "robot_model"
#: Inclination of the needle axis (motor 6) to the horizontal xOy plane, deg (paper: "about 17°").
NEEDLE_INCLINATION_DEG = 17.0

# --- design parameters (mm) -------------------------------------------------------------
#: axis1_x joint origin in base_link: the x carriage at q1 = 0. With q1 = q3 = 50 mm the yaw
#: axis is above the base origin.
AXIS1_ORIGIN = (-50.0, -50.0, 300.0)
#: axis2_z joint origin in the x carriage (the vertical KK40 hangs below the carriage).
AXIS2_ORIGIN = (0.0, 0.0, -20.0)
#: axis3_y joint origin in the z slide.
AXIS3_ORIGIN = (0.0, 50.0, -30.0)
#: axis4_yaw joint origin in the y carriage (the direct-drive motor below it).
AXIS4_ORIGIN = (0.0, 0.0, -40.0)
#: Centre of the transducer face in the yaw link (the yaw axis passes through it).
PROBE_FACE = (0.0, 0.0, -85.0)
#: NIR camera optical centre in the yaw link (looks straight down, beside the probe).
NIR_CAMERA = (0.0, -40.0, -45.0)
#: axis5_depth joint origin (needle carriage at q5 = 0) in the yaw link.
AXIS5_ORIGIN = (0.0, 60.0, -45.0)
#: Needle tip at q5 = q6 = 0 in the yaw link: 2 mm above the face, 7 mm behind the image plane.
NEEDLE_TIP_HOME = (0.0, 7.0, -83.0)
#: Needle holder front face to tip (the exposed needle), and slider (joint 6 origin) to tip.
NEEDLE_EXPOSED_MM = 55.0
NEEDLE_HUB_TO_TIP_MM = 75.0

#: Rough link masses, kg (KK40 carriage + motor, etc.); inertias are of the link's bounding box.
MASSES_KG = {
    "base_link": 6.0,
    "x_carriage": 0.9,
    "z_slide": 0.8,
    "y_carriage": 0.5,
    "yaw_link": 0.25,
    "imaging_unit": 0.3,
    "puncturing_unit": 0.6,
    "needle_carriage": 0.45,
    "needle_slider": 0.08,
}

COLOURS = {
    "white": (0.92, 0.92, 0.92, 1.0),  # supporting unit
    "blue": (0.15, 0.35, 0.8, 1.0),  # positioning unit
    "red": (0.8, 0.12, 0.12, 1.0),  # puncturing unit
    "purple": (0.55, 0.25, 0.7, 1.0),  # imaging unit
    "steel": (0.75, 0.75, 0.78, 1.0),  # needle
    "black": (0.08, 0.08, 0.08, 1.0),  # lenses, transducer face
}


# --- meshes -----------------------------------------------------------------------------
def _rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _frame_from_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z column is ``axis`` (unit), chosen deterministically."""
    z = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def box(center_mm, size_mm, rotation=None) -> np.ndarray:
    """Triangles of a box, shape (12, 3, 3), metres, outward counter-clockwise."""
    hx, hy, hz = (s / 2000.0 for s in size_mm)
    v = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    faces = [  # vertex index = 4*ix + 2*iy + iz
        (0, 1, 3),
        (0, 3, 2),  # -x
        (4, 6, 7),
        (4, 7, 5),  # +x
        (0, 4, 5),
        (0, 5, 1),  # -y
        (2, 3, 7),
        (2, 7, 6),  # +y
        (0, 2, 6),
        (0, 6, 4),  # -z
        (1, 5, 7),
        (1, 7, 3),  # +z
    ]
    tri = v[np.array(faces)]
    if rotation is not None:
        tri = tri @ np.asarray(rotation).T
    return tri + np.asarray(center_mm) / 1000.0


def cylinder(center_mm, axis, radius_mm: float, length_mm: float, segments: int = 20) -> np.ndarray:
    """Triangles of a closed cylinder along ``axis`` centred at ``center_mm``, metres."""
    rot = _frame_from_z(np.asarray(axis, float))
    r, h = radius_mm / 1000.0, length_mm / 2000.0
    ang = 2 * np.pi * np.arange(segments) / segments
    ring = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        a0, a1 = (*ring[i], -h), (*ring[j], -h)
        b0, b1 = (*ring[i], h), (*ring[j], h)
        tris += [(a0, a1, b1), (a0, b1, b0), ((0, 0, h), b0, b1), ((0, 0, -h), a1, a0)]
    return np.array(tris) @ rot.T + np.asarray(center_mm) / 1000.0


def write_stl(path: Path, triangles: np.ndarray, name: str) -> None:
    """Write binary STL (float32, little endian) with computed facet normals."""
    tri = np.asarray(triangles, dtype=np.float64)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    record = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    record["n"] = normals
    record["v"] = tri
    header = f"VeniBot Twin {name} (robot_model/generate.py)".encode().ljust(80, b" ")[:80]
    with path.open("wb") as f:
        f.write(header)
        f.write(np.uint32(len(tri)).tobytes())
        f.write(record.tobytes())


# --- geometry ---------------------------------------------------------------------------
def needle_direction() -> np.ndarray:
    """Unit direction of the needle (motor 6) in the yaw link: towards the image plane and down."""
    a = math.radians(NEEDLE_INCLINATION_DEG)
    return np.array([0.0, -math.cos(a), -math.sin(a)])


def _sub(a, b):
    return tuple(float(x) - float(y) for x, y in zip(a, b, strict=True))


@dataclass(frozen=True)
class Link:
    name: str
    visuals: dict[str, np.ndarray]  # material -> triangles (metres, link frame)
    collision: tuple[tuple[tuple[float, ...], tuple[float, ...]], ...] = ()  # (center_mm, size_mm) boxes


def build_links() -> list[Link]:
    """Visual meshes of every link, in the link frame (metres)."""
    d = needle_direction()
    needle_rot = _rot_x(math.radians(90.0 + NEEDLE_INCLINATION_DEG))  # z -> needle direction
    hub_yaw = np.array(NEEDLE_TIP_HOME) - NEEDLE_HUB_TO_TIP_MM * d  # joint 6 origin in the yaw link
    hub_c = hub_yaw - np.array(AXIS5_ORIGIN)  # ... in the needle carriage
    links = []

    # Supporting unit: base plate, two posts and the top beam (white); the axis-1 KK40 rail (blue).
    x1, y1, z1 = AXIS1_ORIGIN
    white = np.concatenate(
        [
            box((0, 0, 5), (400, 360, 10)),
            box((-185, y1, 165), (30, 40, 310)),
            box((185, y1, 165), (30, 40, 310)),
            box((0, y1, 335), (400, 40, 30)),
        ]
    )
    blue = np.concatenate([box((0, y1, 314), (220, 40, 8)), box((-120, y1, 314), (28, 28, 40))])
    links.append(Link("base_link", {"white": white, "blue": blue}, (((0, 0, 5), (400, 360, 10)),)))

    # Positioning unit (blue): x carriage + vertical KK40, z slide + y KK40, y carriage + yaw motor.
    links.append(
        Link(
            "x_carriage",
            {"blue": np.concatenate([box((0, 0, 5), (50, 40, 10)), box((0, -28, -60), (40, 16, 150))])},
        )
    )
    links.append(
        Link(
            "z_slide",
            {"blue": np.concatenate([box((0, -15, -10), (40, 14, 40)), box((0, 30, -30), (40, 170, 16))])},
        )
    )
    links.append(
        Link(
            "y_carriage",
            {"blue": np.concatenate([box((0, 0, -5), (40, 50, 10)), cylinder((0, 0, -25), (0, 0, 1), 14, 30)])},
        )
    )
    links.append(Link("yaw_link", {"blue": cylinder((0, 0, -5), (0, 0, 1), 25, 10)}))

    # Imaging unit (purple): bracket, probe body, NIR camera; black transducer face and lens.
    fx, fy, fz = PROBE_FACE
    cx, cy, cz = NIR_CAMERA
    purple = np.concatenate(
        [
            box((0, -20, -15), (30, 70, 10)),
            box((fx, fy, fz + 27), (22, 12, 50)),
            box((cx, cy, cz + 12), (20, 20, 18)),
            box((cx, cy + 10, -30), (12, 6, 30)),
        ]
    )
    black = np.concatenate([box((fx, fy, fz + 1), (16, 8, 2)), cylinder((cx, cy, cz + 2), (0, 0, 1), 5, 4)])
    links.append(Link("imaging_unit", {"purple": purple, "black": black}, (((fx, fy, fz + 26), (22, 12, 52)),)))

    # Puncturing unit (red): axis-5 KK40 rail behind the probe, carriage + inclined KK50 rail,
    # slider + needle holder; the needle itself in steel.
    links.append(
        Link(
            "puncturing_unit",
            {"red": np.concatenate([box((0, 88, -38), (40, 130, 14)), box((0, 30, -20), (30, 10, 30))])},
        )
    )
    rail_center = hub_c + 25.0 * d
    links.append(
        Link(
            "needle_carriage",
            {
                "red": np.concatenate(
                    [
                        box((0, 0, 0), (40, 40, 10)),
                        box((-14, hub_c[1] / 2 + 5, hub_c[2] / 2), (12, 20, abs(hub_c[2]) + 10)),
                        box(rail_center + np.array([-14.0, 0, 0]), (14, 16, 100), needle_rot),
                    ]
                )
            },
        )
    )
    # needle_slider frame: z along the needle, origin at the slider (hub); the tip at z = hub-to-tip.
    L = NEEDLE_HUB_TO_TIP_MM
    holder = L - NEEDLE_EXPOSED_MM
    links.append(
        Link(
            "needle_slider",
            {
                "red": np.concatenate(
                    [box((-8, 0, 0), (20, 14, 16)), cylinder((0, 0, holder / 2), (0, 0, 1), 2.5, holder)]
                ),
                "steel": cylinder((0, 0, holder + NEEDLE_EXPOSED_MM / 2), (0, 0, 1), 0.45, NEEDLE_EXPOSED_MM, 8),
            },
            (((0, 0, holder + NEEDLE_EXPOSED_MM / 2), (1, 1, NEEDLE_EXPOSED_MM)),),
        )
    )
    return links


def joint_origins() -> dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(xyz_mm, rpy_rad) of every joint's origin in its parent link."""
    d = needle_direction()
    hub_yaw = np.array(NEEDLE_TIP_HOME) - NEEDLE_HUB_TO_TIP_MM * d
    pi = math.pi
    return {
        "axis1_x": (AXIS1_ORIGIN, (0.0, 0.0, 0.0)),
        "axis2_z": (AXIS2_ORIGIN, (0.0, 0.0, 0.0)),
        "axis3_y": (AXIS3_ORIGIN, (0.0, 0.0, 0.0)),
        "axis4_yaw": (AXIS4_ORIGIN, (0.0, 0.0, 0.0)),
        "imaging_mount": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        "puncturing_mount": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        "axis5_depth": (AXIS5_ORIGIN, (0.0, 0.0, 0.0)),
        "axis6_needle": (_sub(hub_yaw, AXIS5_ORIGIN), (math.radians(90.0 + NEEDLE_INCLINATION_DEG), 0.0, 0.0)),
        "needle_tip_joint": ((0.0, 0.0, NEEDLE_HUB_TO_TIP_MM), (0.0, 0.0, 0.0)),
        # probe_face: x lateral (= yaw x), z along the beam (down): 180 deg about x.
        "probe_face_joint": (PROBE_FACE, (pi, 0.0, 0.0)),
        # NIR camera (optical convention): z along the optical axis (down), x = yaw x.
        "nir_camera_joint": (NIR_CAMERA, (pi, 0.0, 0.0)),
    }


# --- URDF -------------------------------------------------------------------------------
def _f(x: float) -> str:
    """Deterministic float text: the shortest exact round trip (so limits equal axes.toml
    bit for bit), with values below 1e-12 (rounding noise of the geometry) written as 0."""
    x = float(x)
    return "0" if abs(x) < 1e-12 else repr(x)


def _v(values, scale: float = 1.0) -> str:
    return " ".join(_f(v * scale) for v in values)


def _inertial(link: Link) -> str:
    tri = np.concatenate(list(link.visuals.values())).reshape(-1, 3)
    lo, hi = tri.min(axis=0), tri.max(axis=0)
    c, (a, b, h) = (lo + hi) / 2, hi - lo
    m = MASSES_KG[link.name]
    ixx, iyy, izz = m * (b * b + h * h) / 12, m * (a * a + h * h) / 12, m * (a * a + b * b) / 12
    return (
        f'    <inertial>\n      <origin xyz="{_v(c)}" rpy="0 0 0"/>\n      <mass value="{_f(m)}"/>\n'
        f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/>\n    </inertial>\n'
    )


def _link_xml(link: Link) -> str:
    out = [f'  <link name="{link.name}">\n', _inertial(link)]
    for material in link.visuals:
        out.append(
            f'    <visual name="{link.name}_{material}">\n      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
            f'      <geometry>\n        <mesh filename="package://{PACKAGE}/meshes/{link.name}_{material}.stl"/>\n'
            f'      </geometry>\n      <material name="{material}"/>\n    </visual>\n'
        )
    for center, size in link.collision:
        out.append(
            f'    <collision>\n      <origin xyz="{_v(center, 1e-3)}" rpy="0 0 0"/>\n'
            f'      <geometry>\n        <box size="{_v(size, 1e-3)}"/>\n      </geometry>\n    </collision>\n'
        )
    out.append("  </link>\n")
    return "".join(out)


def _joint_xml(name: str, kind: str, parent: str, child: str, origin, axis=None, limit=None) -> str:
    xyz, rpy = origin
    out = [
        f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n',
        f'    <origin xyz="{_v(xyz, 1e-3)}" rpy="{_v(rpy)}"/>\n',
    ]
    if axis is not None:
        out.append(f'    <axis xyz="{_v(axis)}"/>\n')
    if limit is not None:
        lo, hi, vel, eff = limit
        out.append(
            f'    <limit lower="{_f(lo)}" upper="{_f(hi)}" velocity="{_f(vel)}" effort="{_f(eff)}"/>\n'
            '    <dynamics damping="0.0" friction="0.0"/>\n'
        )
    out.append("  </joint>\n")
    return "".join(out)


#: (joint, parent, child, axis in the joint frame) of the six actuated joints, in chain order.
#: Axis 2 points down so that a positive motor-2 position lowers the probe (paper: "motor 2
#: moves downward until a high-quality cross-section view ... is obtained").
ACTUATED = (
    ("axis1_x", "base_link", "x_carriage", (1.0, 0.0, 0.0)),
    ("axis2_z", "x_carriage", "z_slide", (0.0, 0.0, -1.0)),
    ("axis3_y", "z_slide", "y_carriage", (0.0, 1.0, 0.0)),
    ("axis4_yaw", "y_carriage", "yaw_link", (0.0, 0.0, 1.0)),
    ("axis5_depth", "puncturing_unit", "needle_carriage", (0.0, 1.0, 0.0)),
    ("axis6_needle", "needle_carriage", "needle_slider", (0.0, 0.0, 1.0)),
)
#: (joint, parent, child) of the rigid attachments and the named frames.
FIXED = (
    ("imaging_mount", "yaw_link", "imaging_unit"),
    ("puncturing_mount", "yaw_link", "puncturing_unit"),
    ("needle_tip_joint", "needle_slider", "needle_tip"),
    ("probe_face_joint", "imaging_unit", "probe_face"),
    ("us_image_joint", "probe_face", "us_image"),
    ("nir_camera_joint", "imaging_unit", "nir_camera"),
)


def urdf_text(axes: AxesConfig, probe: ProbeCalibration, links: list[Link]) -> str:
    """The URDF document."""
    origins = joint_origins()
    origins["us_image_joint"] = (probe.translation_mm, tuple(math.radians(a) for a in probe.rpy_deg))
    out = [
        '<?xml version="1.0"?>\n',
        "<!-- VeniBot: generated by robot_model/generate.py from resources/axes.toml and resources/probe.toml.\n",
        "     Do not edit by hand; see robot_model/README.md for the geometry and its sources. -->\n",
        '<robot name="venibot">\n',
    ]
    for name, rgba in COLOURS.items():
        out.append(f'  <material name="{name}">\n    <color rgba="{_v(rgba)}"/>\n  </material>\n')
    for link in links:
        out.append(_link_xml(link))
    for frame in ("needle_tip", "probe_face", "us_image", "nir_camera"):
        out.append(f'  <link name="{frame}"/>\n')
    for joint, parent, child, axis in ACTUATED:
        cfg = axes.by_joint(joint)
        limit = (
            cfg.to_si(cfg.min_position),
            cfg.to_si(cfg.max_position),
            cfg.to_si(cfg.max_velocity),
            cfg.max_effort,
        )
        kind = "prismatic" if cfg.kind == "prismatic" else "revolute"
        out.append(_joint_xml(joint, kind, parent, child, origins[joint], axis, limit))
    for joint, parent, child in FIXED:
        out.append(_joint_xml(joint, "fixed", parent, child, origins[joint]))
    out.append("</robot>\n")
    return "".join(out)


def generate(out_dir: Path = HERE, axes_path: Path | None = None, probe_path: Path | None = None) -> list[Path]:
    """Write ``venibot.urdf`` and ``meshes/*.stl`` into ``out_dir``; returns the written paths."""
    axes = load_axes_config(axes_path)
    probe = load_probe_calibration(probe_path)
    links = build_links()
    mesh_dir = out_dir / "meshes"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for link in links:
        for material, tri in link.visuals.items():
            path = mesh_dir / f"{link.name}_{material}.stl"
            write_stl(path, tri, f"{link.name}_{material}")
            written.append(path)
    urdf = out_dir / "venibot.urdf"
    urdf.write_text(urdf_text(axes, probe, links), encoding="utf-8")
    written.append(urdf)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE, help="output folder (default: robot_model/)")
    parser.add_argument("--axes", type=Path, default=None, help="axes.toml (default: resources/axes.toml)")
    parser.add_argument("--probe", type=Path, default=None, help="probe.toml (default: resources/probe.toml)")
    args = parser.parse_args(argv)
    for path in generate(args.out, args.axes, args.probe):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

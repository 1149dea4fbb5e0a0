"""The VeniBot URDF: loads in Pinocchio and yourdfpy, agrees with axes.toml, FK is right."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from app.config import load_axes_config
from app.errors import KinematicsError, ModelError
from app.kinematics import DEFAULT_URDF, REQUIRED_FRAMES, Kinematics, RobotModel
from app.paths import ROBOT_MODEL

HOME = {1: 0.0, 2: 0.0, 3: 0.0, 4: 0.0, 5: 0.0, 6: 0.0}
S17, C17 = math.sin(math.radians(17.0)), math.cos(math.radians(17.0))


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load()


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.load()


def _numbers(text: str) -> list[float] | None:
    try:
        return [float(v) for v in text.split()]
    except ValueError:
        return None


def _assert_same_urdf(committed, regenerated) -> None:
    """Same elements and attributes; numbers equal to 1e-12 (libm may differ by an ulp across machines)."""
    a, b = ET.parse(committed).getroot(), ET.parse(regenerated).getroot()
    ea, eb = list(a.iter()), list(b.iter())
    assert [e.tag for e in ea] == [e.tag for e in eb], (
        f"{committed}: structure differs; run python robot_model/generate.py"
    )
    for x, y in zip(ea, eb, strict=True):
        assert x.keys() == y.keys(), f"{committed}: <{x.tag}> attributes differ"
        for key in x.attrib:
            nx, ny = _numbers(x.get(key)), _numbers(y.get(key))
            if nx is None or ny is None:
                assert x.get(key) == y.get(key), f"{committed}: <{x.tag} {key}> {x.get(key)!r} != {y.get(key)!r}"
            else:
                np.testing.assert_allclose(nx, ny, rtol=0, atol=1e-12, err_msg=f"{committed}: <{x.tag} {key}>")


def _stl(path) -> tuple[bytes, np.ndarray]:
    data = path.read_bytes()
    count = int(np.frombuffer(data[80:84], "<u4")[0])
    assert len(data) == 84 + 50 * count, f"{path}: truncated STL"
    rec = np.frombuffer(data[84:], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    return data[:80], np.concatenate([rec["n"].reshape(count, -1), rec["v"].reshape(count, -1)], axis=1)


def test_committed_urdf_and_meshes_equal_the_regenerated_ones(tmp_path):
    from robot_model.generate import generate

    written = generate(tmp_path)
    assert written, "the generator wrote nothing"
    for path in written:
        committed = ROBOT_MODEL / path.relative_to(tmp_path)
        assert committed.is_file(), f"{committed} is not committed; run python robot_model/generate.py"
        if path.suffix == ".urdf":
            _assert_same_urdf(committed, path)
        else:
            (h1, v1), (h2, v2) = _stl(committed), _stl(path)
            assert h1 == h2 and v1.shape == v2.shape, f"{committed} differs; run python robot_model/generate.py"
            np.testing.assert_allclose(v1, v2, rtol=0, atol=1e-6, err_msg=str(committed))
    shipped = {p.name for p in (ROBOT_MODEL / "meshes").glob("*.stl")}
    assert shipped == {p.name for p in written if p.suffix == ".stl"}, "stale meshes in robot_model/meshes"


def test_the_generator_is_deterministic(tmp_path):
    from robot_model.generate import generate

    first = {p.name: p.read_bytes() for p in generate(tmp_path / "a")}
    second = {p.name: p.read_bytes() for p in generate(tmp_path / "b")}
    assert first == second


def test_a_stale_urdf_is_detected(tmp_path):
    """The comparison above can fail: a changed limit is caught."""
    from robot_model.generate import generate

    generate(tmp_path)
    stale = tmp_path / "stale.urdf"
    stale.write_text((tmp_path / "venibot.urdf").read_text().replace('upper="0.05"', 'upper="0.051"'))
    with pytest.raises(AssertionError):
        _assert_same_urdf(stale, tmp_path / "venibot.urdf")


def test_urdf_limits_equal_axes_toml():
    """Read the URDF as plain XML (independently of RobotModel) and compare with axes.toml."""
    axes = load_axes_config()
    joints = {j.get("name"): j for j in ET.parse(DEFAULT_URDF).getroot().iter("joint")}
    for cfg in axes.axes.values():
        joint = joints[cfg.joint]
        assert joint.get("type") == cfg.kind
        limit = joint.find("limit")
        assert float(limit.get("lower")) == pytest.approx(cfg.to_si(cfg.min_position), abs=1e-12)
        assert float(limit.get("upper")) == pytest.approx(cfg.to_si(cfg.max_position), abs=1e-12)
        assert float(limit.get("velocity")) == pytest.approx(cfg.to_si(cfg.max_velocity), abs=1e-12)
        assert float(limit.get("effort")) == pytest.approx(cfg.max_effort, abs=1e-12)


def test_loads_in_pinocchio_with_mesh_geometry(robot):
    assert robot.model.nq == 6
    for frame in REQUIRED_FRAMES:
        robot.frame_id(frame)
    visual = robot.build_geometry("visual")
    collision = robot.build_geometry("collision")
    assert visual.ngeoms >= 10 and collision.ngeoms >= 1
    stem = lambda g: g.meshPath.rsplit("/", 1)[-1].removesuffix(".stl")  # noqa: E731
    names = {stem(g) for g in visual.geometryObjects}
    assert {"base_link_white", "imaging_unit_purple", "needle_carriage_red", "x_carriage_blue"} <= names
    for g in visual.geometryObjects:
        assert g.meshPath.endswith(".stl")
        assert g.geometry.num_tris > 0  # the STL was really read
    colour = {stem(g): tuple(np.round(g.meshColor, 2)) for g in visual.geometryObjects}
    assert colour["base_link_white"] == (0.92, 0.92, 0.92, 1.0)
    assert colour["needle_carriage_red"][0] > 0.5 > colour["needle_carriage_red"][2]


def test_loads_in_yourdfpy_and_agrees_with_pinocchio(robot):
    yourdfpy = pytest.importorskip("yourdfpy")
    urdf = yourdfpy.URDF.load(str(DEFAULT_URDF), load_meshes=True, build_scene_graph=True)
    assert urdf.actuated_joint_names == [robot.axes[a].joint for a in range(1, 7)]
    assert len(urdf.scene.geometry) >= 10
    rng = np.random.default_rng(7)
    for _ in range(5):
        pos = {a: rng.uniform(robot.axes[a].min_position, robot.axes[a].max_position) for a in range(1, 7)}
        urdf.update_cfg(robot.q_from_positions(pos))
        poses = robot.fk(pos)
        for frame in ("needle_tip", "probe_face", "us_image", "nir_camera", "needle_carriage"):
            np.testing.assert_allclose(urdf.get_transform(frame, "base_link"), poses[f"base_T_{frame}"], atol=1e-9)


def test_fk_at_home_is_hand_computed(robot):
    poses = robot.fk(HOME)
    # yaw joint: (-50, -50, 300) + (0, 0, -20) + (0, 50, -30) + (0, 0, -40) mm
    np.testing.assert_allclose(poses["base_T_yaw_link"][:3, 3], [-0.050, 0.0, 0.210], atol=1e-12)
    np.testing.assert_allclose(poses["base_T_probe_face"][:3, 3], [-0.050, 0.0, 0.125], atol=1e-12)
    np.testing.assert_allclose(poses["base_T_needle_tip"][:3, 3], [-0.050, 0.007, 0.127], atol=1e-12)
    # the beam (probe_face z) points down, the needle descends at 17 deg towards -y
    np.testing.assert_allclose(poses["base_T_probe_face"][:3, 2], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(poses["base_T_needle_tip"][:3, 2], [0, -C17, -S17], atol=1e-12)
    assert set(poses) >= {f"base_T_{f}" for f in REQUIRED_FRAMES}
    for t in poses.values():
        assert t.shape == (4, 4)


def test_fk_of_a_moved_configuration_is_hand_computed(robot):
    pos = {1: 10.0, 2: 20.0, 3: 30.0, 4: 90.0, 5: 10.0, 6: 20.0}
    poses = robot.fk(pos)
    yaw = np.array([-40.0, 30.0, 190.0])  # axis 2 lowers the probe by 20 mm
    np.testing.assert_allclose(poses["base_T_yaw_link"][:3, 3] * 1e3, yaw, atol=1e-9)
    # tip in the yaw frame, then yaw +90 deg maps (x, y) -> (-y, x)
    tip_y = np.array([0.0, 7.0 + 10.0 - 20.0 * C17, -83.0 - 20.0 * S17])
    expected = yaw + np.array([-tip_y[1], tip_y[0], tip_y[2]])
    np.testing.assert_allclose(poses["base_T_needle_tip"][:3, 3] * 1e3, expected, atol=1e-9)
    np.testing.assert_allclose(poses["base_T_needle_tip"][:3, 2], [C17, 0.0, -S17], atol=1e-12)
    np.testing.assert_allclose(poses["base_T_probe_face"][:3, 3] * 1e3, yaw + [0, 0, -85.0], atol=1e-9)


def test_fk_rejects_bad_positions(robot):
    with pytest.raises(KinematicsError, match="axis 6 position is missing"):
        robot.fk({1: 0, 2: 0, 3: 0, 4: 0, 5: 0})
    with pytest.raises(KinematicsError, match="not finite"):
        robot.fk({**HOME, 3: float("nan")})
    with pytest.raises(KinematicsError, match=r"axis 5 position 51\.0000 mm is outside travel 0–50 mm"):
        robot.fk({**HOME, 5: 51.0})
    with pytest.raises(KinematicsError, match="unknown axes"):
        robot.fk({**HOME, 7: 0.0})
    with pytest.raises(KinematicsError, match="unknown frame"):
        robot.frame_pose(HOME, "gripper")


def test_q_round_trip(robot):
    pos = {1: 12.5, 2: 3.0, 3: 99.0, 4: -45.0, 5: 7.0, 6: 59.0}
    back = robot.positions_from_q(robot.q_from_positions(pos))
    assert back == pytest.approx(pos)


# --- malformed URDFs ---------------------------------------------------------------------
def _variant(tmp_path, edit):
    text = DEFAULT_URDF.read_text()
    path = tmp_path / "bad.urdf"
    path.write_text(edit(text))
    return path


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda t: t[: len(t) // 2], "malformed URDF"),
        (lambda t: "<robott/>", "root element is <robott>"),
        (
            lambda t: t.replace('<parent link="z_slide"/>', '<parent link="nolink"/>'),
            r"parent link \[nolink\] of joint \[axis3_y\] not found",
        ),
        (lambda t: t.replace('upper="0.05"', 'upper="abc"'), r"upper value \(abc\) is not a valid float"),
        (lambda t: t.replace('name="axis6_needle"', 'name="axis6_renamed"'), "axis 6: joint 'axis6_needle'"),
        (
            lambda t: re.sub(r'(<joint name="axis5_depth".*?upper=")0\.05"', r'\g<1>0.06"', t, flags=re.S),
            r"axis 5 \(axis5_depth\): URDF upper limit 0\.06 disagrees",
        ),
        (
            lambda t: re.sub(r'(<joint name="axis1_x".*?velocity=")0\.05"', r'\g<1>0.5"', t, flags=re.S),
            "axis 1 .* velocity",
        ),
        (
            lambda t: re.sub(r'<joint name="axis3_y" type="prismatic">', '<joint name="axis3_y" type="revolute">', t),
            "axis 3: joint 'axis3_y' is JointModelR",
        ),
        (
            lambda t: re.sub(r'  <joint name="us_image_joint".*?</joint>\n', "", t, flags=re.S).replace(
                '  <link name="us_image"/>\n', ""
            ),
            r"missing frame\(s\) \['us_image'\]",
        ),
    ],
)
def test_malformed_urdf_raises_model_error_naming_the_file(tmp_path, edit, fragment):
    path = _variant(tmp_path, edit)
    with pytest.raises(ModelError, match=fragment) as info:
        RobotModel.load(path)
    assert info.value.path == str(path)
    assert str(path) in str(info.value)


def test_missing_urdf_raises_model_error(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        RobotModel.load(tmp_path / "nope.urdf")


def test_kinematics_rejects_a_urdf_whose_chain_is_not_venibot(tmp_path):
    # hang axis 5 on the base instead of the yaw link: the closed form must refuse it
    path = _variant(tmp_path, lambda t: t.replace('<parent link="puncturing_unit"/>', '<parent link="base_link"/>'))
    with pytest.raises(ModelError, match="axis 5 must hang on axis 4"):
        Kinematics.load(urdf_path=path)


def test_frame_transforms_are_rigid(kin):
    for t in kin.fk({1: 40.0, 2: 70.0, 3: 20.0, 4: 33.0, 5: 25.0, 6: 40.0}).values():
        np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(t[:3, :3]) == pytest.approx(1.0)


def test_robot_model_package_loader_and_uris():
    import robot_model

    assert robot_model.load().model.nq == 6
    for joint in ET.parse(robot_model.URDF_PATH).getroot().iter("mesh"):
        assert robot_model.resolve_uri(joint.get("filename")).is_file()


def test_visual_model_poses_follow_fk(robot):
    from app.kinematics import VisualModel

    visual = VisualModel(robot)
    assert {m.link for m in visual.meshes} >= {"base_link", "imaging_unit", "needle_slider", "yaw_link"}
    pos = {1: 30.0, 2: 40.0, 3: 70.0, 4: -20.0, 5: 10.0, 6: 25.0}
    poses = visual.poses(pos)
    fk = robot.fk(pos)
    for mesh in visual.meshes:
        # every mesh is drawn in its link's frame (origin 0 0 0 in the URDF visuals)
        np.testing.assert_allclose(poses[mesh.name], fk[f"base_T_{mesh.link}"], atol=1e-12)
        assert mesh.mesh_path.endswith(".stl") and len(mesh.rgba) == 4

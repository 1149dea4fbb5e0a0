"""``venibot kinematics``: JSON output and one-line errors with exit code 2."""

from __future__ import annotations

import json

import pytest

from app.cli import main


def _run(capsys, *argv: str) -> tuple[int, dict | None, str]:
    code = main(["kinematics", *argv])
    captured = capsys.readouterr()
    return code, (json.loads(captured.out) if captured.out.strip() else None), captured.err


def test_info(capsys):
    code, out, _ = _run(capsys, "info")
    assert code == 0
    assert out["needle_column_px"] == pytest.approx(34.5)
    assert out["reachable_depth_mm"][0] < 1.0 < 15.0 < out["reachable_depth_mm"][1]


def test_ik_prints_fk_verified_targets(capsys):
    code, out, _ = _run(capsys, "ik", "34.5", "20", "1=50", "2=60", "3=50", "4=0")
    assert code == 0
    assert set(out["targets_mm"]) == {"5", "6"} and out["tip_error_mm"] <= 0.01
    assert out["defaulted_to_home"] == []


def test_ik_with_lateral_correction(capsys):
    code, out, _ = _run(capsys, "ik", "44.5", "20", "1=50", "2=60", "3=50", "4=0", "--correct-lateral")
    assert code == 0 and out["corrected"] is True
    assert out["targets_mm"]["1"] == pytest.approx(50 + 10 * 14.4 / 70)


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (("ik", "44.5", "20", "1=50", "2=60", "3=50", "4=0"), "off the needle plane"),
        (("ik", "34.5", "65", "1=50", "2=60", "3=50", "4=0"), "axis 5 target"),
        (("ik", "80", "20"), "outside the 70 x 70 image"),
        (("fk", "--frame", "gripper"), "unknown frame"),
    ],
)
def test_errors_exit_2_with_one_line(capsys, argv, fragment):
    code, out, err = _run(capsys, *argv)
    assert code == 2 and out is None
    assert fragment in err and len(err.strip().splitlines()) == 1


def test_fk_and_pixel(capsys):
    code, out, _ = _run(capsys, "fk", "5=10", "--frame", "needle_tip")
    assert code == 0 and list(out["frames"]) == ["needle_tip"]
    assert out["defaulted_to_home"] == [1, 2, 3, 4, 6]
    assert out["frames"]["needle_tip"]["translation_mm"][1] == pytest.approx(17.0)  # 7 mm + 10 mm of axis 5
    code, out, _ = _run(capsys, "pixel", "34.5", "0", "1=50", "3=50")
    assert code == 0 and out["probe_face_mm"][2] == pytest.approx(12 / 70)

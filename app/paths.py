"""Where the project's data files live (resources/, robot_model/)."""

from __future__ import annotations

from pathlib import Path

#: Repository (or installed distribution) root holding ``resources/`` and ``robot_model/``.
ROOT = Path(__file__).resolve().parent.parent
#: Shipped configuration, models and weights.
RESOURCES = ROOT / "resources"
#: URDF, meshes and the mesh generator.
ROBOT_MODEL = ROOT / "robot_model"


def resource(*parts: str) -> Path:
    """Path of a shipped resource, e.g. ``resource("axes.toml")``."""
    return RESOURCES.joinpath(*parts)

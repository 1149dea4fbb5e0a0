"""VeniBot's robot description: ``venibot.urdf``, its meshes and the generator.

``load()`` returns the checked Pinocchio model (:class:`app.kinematics.RobotModel`);
viewers can use :data:`URDF_PATH` with :data:`PACKAGE_DIRS` to resolve the
``package://robot_model/meshes/...`` URIs.
"""

from __future__ import annotations

from pathlib import Path

#: This folder.
HERE = Path(__file__).resolve().parent
#: The generated URDF.
URDF_PATH = HERE / "venibot.urdf"
#: Generated binary STL meshes.
MESH_DIR = HERE / "meshes"
#: Folders against which ``package://robot_model/...`` resolves (the repository root).
PACKAGE_DIRS = (str(HERE.parent),)


def resolve_uri(uri: str) -> Path:
    """Path of a mesh URI of this URDF (``package://robot_model/...`` or a plain path)."""
    prefix = "package://"
    if uri.startswith(prefix):
        return HERE.parent / uri[len(prefix) :]
    return (HERE / uri).resolve()


def load(urdf_path: str | Path | None = None):
    """Load the URDF into Pinocchio, checked against ``resources/axes.toml``.

    Returns
    -------
    app.kinematics.RobotModel
    """
    from app.kinematics.model import RobotModel

    return RobotModel.load(urdf_path if urdf_path is not None else URDF_PATH)

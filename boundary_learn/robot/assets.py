"""Locating bundled robot assets and resolving ``package://`` URIs.

The default robots come from the ``example-robot-data`` wheel (BSD-3, a cmeel package): it has no
Python module, its files live under ``<site-packages>/cmeel.prefix/share/example-robot-data/``.
URDFs there refer to meshes as ``package://example-robot-data/robots/...``.
"""

from __future__ import annotations

import hashlib
import sys
import sysconfig
from dataclasses import dataclass, field
from pathlib import Path

from boundary_learn.errors import MeshNotFoundError, RobotModelError

_ERD = "example-robot-data"


def example_robot_data_root() -> Path:
    """Return the ``share/example-robot-data`` folder of the installed ``example-robot-data`` wheel.

    Raises :class:`RobotModelError` if the package is not installed.
    """
    candidates: list[Path] = []
    for key in ("purelib", "platlib"):
        candidates.append(Path(sysconfig.get_paths()[key]) / "cmeel.prefix" / "share" / _ERD)
    for p in sys.path:
        candidates.append(Path(p) / "cmeel.prefix" / "share" / _ERD)
    for c in candidates:
        if (c / "robots").is_dir():
            return c
    raise RobotModelError(
        "the 'example-robot-data' package is not installed (needed for the bundled robots); "
        "install it with `pip install example-robot-data` or pass --urdf PATH"
    )


def resolve_uri(uri: str, *, base_dir: Path, package_dirs: dict[str, Path] | None = None) -> Path:
    """Resolve a URDF mesh URI to an absolute path.

    Handles ``package://NAME/rest`` (looked up in ``package_dirs``, then ``example-robot-data``,
    then by walking up from ``base_dir`` to a folder called NAME), ``file://`` and relative paths
    (relative to the URDF's folder). Does not check that the file exists.
    """
    if uri.startswith("package://"):
        rest = uri[len("package://") :]
        name, _, sub = rest.partition("/")
        if package_dirs and name in package_dirs:
            return Path(package_dirs[name]) / sub
        if name == _ERD:
            try:
                return example_robot_data_root() / sub
            except RobotModelError:
                pass
        for parent in [base_dir, *base_dir.parents]:
            if parent.name == name:
                return parent / sub
            if (parent / name).is_dir():
                return parent / name / sub
        return base_dir / sub
    if uri.startswith("file://"):
        return Path(uri[len("file://") :])
    p = Path(uri)
    return p if p.is_absolute() else (base_dir / p)


def require_file(path: Path, what: str) -> Path:
    """Return ``path`` if it is a file, else raise a clear error naming ``what``."""
    if not path.is_file():
        raise MeshNotFoundError(f"{what}: file not found: {path}")
    return path


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class RobotPreset:
    """A bundled robot: where its URDF/SRDF are and which joints are locked.

    Attributes:
        name: preset name used by ``--robot``.
        urdf: URDF path relative to the example-robot-data root.
        srdf: SRDF path relative to the root, or ``None`` (allowed pairs are then computed).
        locked_joints: joints held fixed (rad or m), e.g. the Panda fingers, closed.
        end_effector: frame used as the task-space point (controller, manipulability).
        description: one line for ``robot info``.
    """

    name: str
    urdf: str
    srdf: str | None
    locked_joints: dict[str, float] = field(default_factory=dict)
    end_effector: str | None = None
    description: str = ""


PRESETS: dict[str, RobotPreset] = {
    "panda": RobotPreset(
        name="panda",
        urdf="robots/panda_description/urdf/panda.urdf",
        srdf="robots/panda_description/srdf/panda.srdf",
        locked_joints={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
        end_effector="panda_hand_tcp",
        description="Franka Emika Panda, 7 DoF, fingers fixed closed (example-robot-data)",
    ),
    "ur5": RobotPreset(
        name="ur5",
        urdf="robots/ur_description/urdf/ur5_robot.urdf",
        srdf="robots/ur_description/srdf/ur5.srdf",
        end_effector="tool0",
        description="Universal Robots UR5, 6 DoF (example-robot-data)",
    ),
}


def preset_paths(name: str) -> tuple[RobotPreset, Path, Path | None]:
    """Return (preset, urdf path, srdf path or None) for a bundled robot name."""
    if name not in PRESETS:
        raise RobotModelError(
            f"unknown robot {name!r}; bundled robots: {', '.join(sorted(PRESETS))} "
            "(or pass --urdf PATH [--srdf PATH])"
        )
    preset = PRESETS[name]
    root = example_robot_data_root()
    urdf = root / preset.urdf
    srdf = root / preset.srdf if preset.srdf else None
    return preset, urdf, srdf

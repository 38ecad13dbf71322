"""Locating bundled robot assets and resolving ``package://`` URIs.

The default robots come from the ``example-robot-data`` wheel (BSD-3, a cmeel package): it has no
Python module, its files live under ``<site-packages>/cmeel.prefix/share/example-robot-data/``.
URDFs there refer to meshes as ``package://example-robot-data/robots/...``.
"""

from __future__ import annotations

import hashlib
import sys
import sysconfig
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


def missing_file_message(what: str, path: str | Path) -> str:
    """``"<what> file not found: PATH"``, or that PATH is a directory (a file was expected)."""
    if Path(path).is_dir():
        return f"{what} {path} is a directory, not a file; give the {what} file itself"
    return f"{what} file not found: {path}"

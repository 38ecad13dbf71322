"""The trained models that ship with the toolkit, found wherever the package is installed.

The files of the checkout's top-level ``models/`` folder (the model files and their cards) are
installed with the package as the data package ``boundary_learn._model_files`` and located with
:mod:`importlib.resources`, so they are there for a user who ran ``pip install`` and works in
their own folder, as a robot-description package's meshes travel with it. In a source checkout
(editable install, or the repository on ``sys.path``) the same folder is the checkout's
``models/``.

A robot profile's ``[models]`` file names resolve, in order, against: an explicit file
(``--sca-model`` / ``--jsdf-model``), a model folder given by the user (``--model-dir``), then
the bundled models (:func:`resolve`). Nothing here writes: the installed copy is read-only for
the toolkit (``certify --write`` refuses it and takes ``--out``; :func:`is_installed_bundle`).

>>> from boundary_learn import load_model, models
>>> models.available()                     # doctest: +SKIP
['panda_jsdf', 'panda_jsdf_compact', ..., 'ur5_sca']
>>> sca = load_model("panda_sca")            # the evaluator (torch-free)
>>> models.path("panda_sca")               # doctest: +SKIP
PosixPath('.../boundary_learn/_model_files/panda_sca.npz')
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

from boundary_learn.errors import BoundaryLearnError

__all__ = [
    "BundledModelNotFoundError",
    "as_path",
    "available",
    "bundled_dir",
    "is_bundled_name",
    "is_installed_bundle",
    "path",
    "resolve",
]

#: The data package that holds the shipped model files (``models/`` of the checkout).
DATA_PACKAGE = "boundary_learn._model_files"
_SUFFIX = ".npz"


class BundledModelNotFoundError(BoundaryLearnError):
    """A name that is not one of the bundled models."""


@functools.cache
def bundled_dir() -> Path | None:
    """Folder of the bundled model files, or None when this installation has none.

    The installed data package first; else, for a source tree on ``sys.path`` without an
    install, the checkout's ``models/`` beside the package."""
    try:
        root = resources.files(DATA_PACKAGE)
        p = Path(str(root))
        if p.is_dir() and any(p.glob(f"*{_SUFFIX}")):
            return p
    except (ModuleNotFoundError, TypeError, ValueError):  # pragma: no cover - no data package
        pass
    p = Path(__file__).resolve().parents[1] / "models"  # pragma: no cover - bare source tree
    return p if p.is_dir() and any(p.glob(f"*{_SUFFIX}")) else None  # pragma: no cover


def available() -> list[str]:
    """Names of the bundled models (file names without ``.npz``), sorted."""
    d = bundled_dir()
    return sorted(f.stem for f in d.glob(f"*{_SUFFIX}")) if d is not None else []


def is_bundled_name(name: str | Path) -> bool:
    """True when ``name`` is a bare bundled-model name (``"panda_sca"`` or
    ``"panda_sca.npz"``, no folder) that is not a file in the working directory."""
    s = str(name)
    if not s or "/" in s or "\\" in s or Path(s).exists():
        return False
    stem = s[: -len(_SUFFIX)] if s.endswith(_SUFFIX) else s
    return stem in available()


def path(name: str) -> Path:
    """Path of bundled model ``name`` (``"panda_sca"``, with or without ``.npz``).

    Raises :class:`BundledModelNotFoundError` naming the bundled models when there is none."""
    stem = name[: -len(_SUFFIX)] if name.endswith(_SUFFIX) else name
    d = bundled_dir()
    if d is not None and "/" not in stem and (d / f"{stem}{_SUFFIX}").is_file():
        return d / f"{stem}{_SUFFIX}"
    names = ", ".join(available()) or "none in this installation"
    raise BundledModelNotFoundError(
        f"{name!r} is not a bundled model (bundled: {names}); give a model file's path instead"
    )


def as_path(name_or_path: str | Path) -> Path:
    """``name_or_path`` as a file path: a bundled model's path for a bare bundled name
    (:func:`is_bundled_name`), else the path unchanged."""
    if is_bundled_name(name_or_path):
        return path(str(name_or_path))
    return Path(name_or_path)


def resolve(file_name: str, model_dir: str | Path | None = None) -> Path:
    """Where model file ``file_name`` (a profile's ``[models]`` entry) is taken from.

    ``model_dir / file_name`` when ``model_dir`` is given and holds it; else the bundled file
    of that name when there is one; else the first candidate (``model_dir / file_name``, or the
    bundled folder's) so that the caller's "not found" error names a real place."""
    candidates: list[Path] = []
    if model_dir is not None:
        candidates.append(Path(model_dir) / file_name)
    d = bundled_dir()
    if d is not None:
        candidates.append(d / file_name)
    for c in candidates:
        if c.is_file():
            return c
    return candidates[0] if candidates else Path(file_name)


def is_installed_bundle(p: str | Path) -> bool:
    """True when ``p`` lies in the bundled model folder of an installed package (a wheel in
    site-packages), which the toolkit must never write into. The checkout's own ``models/``
    (editable install) is the project's source of the models and is not protected."""
    d = bundled_dir()
    if d is None:
        return False
    try:
        Path(p).resolve().relative_to(d.resolve())
    except ValueError:
        return False
    return not (d.resolve().parent / "pyproject.toml").is_file()

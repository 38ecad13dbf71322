"""Find and load the learned boundary models a scenario needs (with clear errors)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from boundary_learn.errors import BoundaryLearnError

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel

__all__ = ["DEFAULT_MODEL_DIR", "MODEL_FILES", "SCA_FORMS", "ModelNotFoundError", "load_models"]

#: Default folder of the shipped models (relative to the working directory).
DEFAULT_MODEL_DIR = Path("models")

#: File names inside a model folder (classification-form SCA, the paper's).
MODEL_FILES = {"sca": "panda_sca.npz", "sca_distance": "panda_sca_distance.npz",
               "jsdf": "panda_jsdf.npz"}

#: SCA forms → model-file key.
SCA_FORMS = {"classification": "sca", "distance": "sca_distance"}


class ModelNotFoundError(BoundaryLearnError):
    """A model file a scenario needs is not in the model folder."""


def model_path(model_dir: str | Path, which: str) -> Path:
    """Path of the ``which`` (``"sca"`` | ``"jsdf"``) model file in ``model_dir``."""
    return Path(model_dir) / MODEL_FILES[which]


def load_models(model_dir: str | Path, robot: RobotModel, *, sca: bool, jsdf: bool,
                sca_form: str = "classification") -> tuple[Any, Any]:
    """(SCA evaluator or None, JSDF evaluator or None) from ``model_dir``.

    ``sca_form``: ``"classification"`` (the paper's, ``panda_sca.npz``) or ``"distance"``
    (metres, ``panda_sca_distance.npz``).

    Raises :class:`ModelNotFoundError` for a missing file and
    :class:`~boundary_learn.errors.RobotMismatchError` for a model made for another robot.
    """
    from boundary_learn import load_model
    from boundary_learn.errors import ConfigError

    if sca_form not in SCA_FORMS:
        raise ConfigError(f"unknown SCA form {sca_form!r}; choose one of {', '.join(SCA_FORMS)}")
    out: list[Any] = []
    for which, need in ((SCA_FORMS[sca_form], sca), ("jsdf", jsdf)):
        if not need:
            out.append(None)
            continue
        p = model_path(model_dir, which)
        if not p.is_file():
            raise ModelNotFoundError(
                f"model file {p} not found (needed for the {which.split('_')[0].upper()} "
                "constraint); train and "
                f"export it, or pass --model-dir with a folder holding {MODEL_FILES[which]}"
            )
        m = load_model(p, robot=robot, joint_names=list(robot.joint_names))
        kind = which.split("_")[0]
        if getattr(m, "kind", kind) != kind:
            raise ConfigError(f"{p} holds a {m.kind!r} model, expected {kind!r}")
        out.append(m)
    return out[0], out[1]

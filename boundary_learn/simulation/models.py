"""Find and load the learned boundary models a scenario needs (with clear errors).

File names come from the robot's profile (``[models]`` of its TOML file,
:meth:`~boundary_learn.robot.profile.RobotProfile.model_file`) and resolve, in order, against
``--sca-model FILE`` / ``--jsdf-model FILE``, the folder ``--model-dir`` (when given), then the
models bundled with the package (:mod:`boundary_learn.models`), so the shipped models are found
from any working directory.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from boundary_learn.errors import BoundaryLearnError

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel
    from boundary_learn.robot.profile import RobotProfile

__all__ = ["DEFAULT_MODEL_DIR", "SCA_FORMS", "ModelNotFoundError", "load_models", "model_path"]

#: Default model folder: None, i.e. only the models bundled with the package
#: (:func:`boundary_learn.models.bundled_dir`; the checkout's ``models/`` in a source tree).
DEFAULT_MODEL_DIR: Path | None = None

#: SCA forms → model kind (:data:`boundary_learn.robot.profile.MODEL_KINDS`).
SCA_FORMS = {"classification": "sca", "distance": "sca_distance", "pairwise": "sca_pairwise"}


class ModelNotFoundError(BoundaryLearnError):
    """A model file a scenario needs is not in the model folder."""


def model_path(model_dir: str | Path | None, which: str, profile: RobotProfile,
               override: str | Path | None = None) -> Path:
    """Path of model ``which`` (``"sca"`` | ``"sca_distance"`` | ``"jsdf"``): ``override`` if
    given, else the profile's file in ``model_dir`` (when given and there), else the bundled
    one (:meth:`~boundary_learn.robot.profile.RobotProfile.model_path`)."""
    if override is not None:
        from boundary_learn.models import as_path

        return as_path(override)  # a file, or a bundled model's name
    return profile.find_model(which, model_dir)


def load_models(model_dir: str | Path | None, robot: RobotModel, *, sca: bool, jsdf: bool,
                profile: RobotProfile, sca_form: str = "classification",
                sca_model: str | Path | None = None,
                jsdf_model: str | Path | None = None) -> tuple[Any, Any]:
    """(SCA evaluator or None, JSDF evaluator or None) for ``robot``.

    Args:
        model_dir: folder searched first for the profile's file names (None: the bundled
            models only).
        robot: the robot the models must have been trained for (URDF/SRDF identity checked).
        sca, jsdf: which models are needed.
        profile: the robot's profile (file names).
        sca_form: ``"classification"`` (the paper's, kind ``sca``), ``"distance"`` (metres,
            kind ``sca_distance``) or ``"pairwise"`` (metres, one head per link pair with
            certified pair margins, kind ``sca_pairwise``).
        sca_model, jsdf_model: explicit files (``--sca-model``/``--jsdf-model``), instead of
            ``model_dir``'s.

    Raises :class:`ModelNotFoundError` for a missing file and
    :class:`~boundary_learn.errors.RobotMismatchError` for a model made for another robot.
    """
    from boundary_learn import load_model
    from boundary_learn.errors import ConfigError

    if sca_form not in SCA_FORMS:
        raise ConfigError(f"unknown SCA form {sca_form!r}; choose one of {', '.join(SCA_FORMS)}")
    out: list[Any] = []
    for which, need, override, opt in ((SCA_FORMS[sca_form], sca, sca_model, "--sca-model"),
                                       ("jsdf", jsdf, jsdf_model, "--jsdf-model")):
        if not need:
            out.append(None)
            continue
        p = model_path(model_dir, which, profile, override)
        kind = which.split("_")[0]
        if not p.is_file():
            where = ("in --model-dir or among the bundled models" if model_dir is not None
                     else "among the bundled models")
            hint = (f"check {opt}" if override is not None else
                    f"no {profile.model_file(which)} {where}; train and export it, then pass "
                    f"--model-dir with the folder holding it (or {opt} FILE)")
            raise ModelNotFoundError(
                f"model file {p} not found (needed for the {kind.upper()} constraint on "
                f"{profile.name}); {hint}"
            )
        m = load_model(p, robot=robot, joint_names=list(robot.joint_names))
        if getattr(m, "kind", kind) != kind:
            raise ConfigError(f"{p} holds a {m.kind!r} model, expected {kind!r}")
        form = getattr(m, "form", None)
        if kind == "sca" and form is not None and form != sca_form:
            other = next((f for f in SCA_FORMS if f == form), None)
            hint = (f"pass --sca-form {other}" if other is not None else
                    f"give a {sca_form}-form model")
            raise ConfigError(
                f"{p} is a {form}-form SCA model (its metadata), not the {sca_form} form "
                f"asked for (--sca-form {sca_form}): its Γ would be read in the wrong units; "
                f"{hint}")
        out.append(m)
    return out[0], out[1]

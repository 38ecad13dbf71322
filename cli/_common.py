"""Shared CLI pieces: consoles, error handling (one line, exit code 2), robot options, checks.

Error policy (README: "user errors print one line and exit with code 2"):

* :class:`~boundary_learn.errors.BoundaryLearnError` (raised anywhere, worker processes included),
  ``OSError`` with a file name (missing file, permission, disk full, read-only file system) and
  ``MemoryError`` are user / environment errors: one line ``error: …`` on stderr, exit code 2.
* Anything else is a bug: one line naming the exception, a bug-report hint, exit code 1; with the
  root option ``--debug`` (or ``BOUNDARY_LEARN_DEBUG=1``) the traceback is shown instead.
* Ctrl-C: one line, exit code 130 (everything written so far is intact; re-run to resume).
"""

from __future__ import annotations

import contextlib
import errno
import functools
import json
import os
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from typer._click.exceptions import ClickException

from boundary_learn.errors import (
    BoundaryLearnError,
    ConfigError,
    DiskSpaceError,
    OutputExistsError,
)

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

DEBUG_ENV = "BOUNDARY_LEARN_DEBUG"
BUG_HINT = (
    "this is a bug in boundary_learn: re-run with --debug (or BOUNDARY_LEARN_DEBUG=1) for the "
    "traceback and report it with the command line"
)


class _State:
    debug: bool = False


STATE = _State()


def debug_enabled() -> bool:
    """``--debug`` was given, or ``BOUNDARY_LEARN_DEBUG`` is set to a true value."""
    env = os.environ.get(DEBUG_ENV, "").strip().lower()
    return STATE.debug or env not in ("", "0", "false", "no", "off")


def one_line(text: str) -> str:
    """Collapse a message onto one line (newlines become '; ')."""
    parts = [p.strip() for p in str(text).splitlines() if p.strip()]
    return "; ".join(parts)


def _os_error_message(e: OSError) -> str:
    name = e.filename if e.filename is not None else ""
    what = f" {name}" if name else ""
    if isinstance(e, FileNotFoundError):
        return f"file or directory not found:{what} (check the path)"
    if isinstance(e, PermissionError):
        return f"permission denied:{what} (choose a path you can write, or fix its permissions)"
    if isinstance(e, IsADirectoryError):
        return f"{name or 'path'} is a directory, a file was expected (check the path)"
    if isinstance(e, NotADirectoryError):
        return f"a part of {name or 'the path'} is not a directory (check the path)"
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"no space left on the device while writing{what}: free some space and re-run "
                "the same command (finished shards / checkpoints are kept)")
    if e.errno == errno.EROFS:
        return f"read-only file system:{what} (choose another --out)"
    return f"{e.strerror or e}:{what}"


def _unwrap(e: BaseException) -> BaseException:
    """The user error inside a wrapper (a worker's exception, an exception group)."""
    seen = 0
    cur: BaseException = e
    while seen < 10 and not isinstance(cur, BoundaryLearnError):
        nxt = cur.__cause__ or (
            cur.__context__ if not cur.__suppress_context__ else None
        )
        if nxt is None or type(nxt).__name__ == "_RemoteTraceback":
            break
        cur = nxt
        seen += 1
    return cur if isinstance(cur, BoundaryLearnError | OSError | MemoryError) else e


def classify(e: BaseException) -> tuple[int, str]:
    """(exit code, one-line message) for an exception escaping a command."""
    inner = _unwrap(e)
    if isinstance(inner, BoundaryLearnError):
        return inner.exit_code, f"error: {one_line(str(inner))}"
    if isinstance(inner, MemoryError) or type(inner).__name__ == "OutOfMemoryError":
        return 2, ("error: out of memory: use fewer rows (--n, --max-rows, --batch-size) or "
                   "fewer --workers")
    if isinstance(inner, OSError):
        return 2, f"error: {one_line(_os_error_message(inner))}"
    return 1, f"internal error: {type(e).__name__}: {one_line(str(e))[:300]} — {BUG_HINT}"


def report_error(e: BaseException) -> int:
    """Print the one line for ``e`` on stderr and return the exit code."""
    code, msg = classify(e)
    typer.echo(msg, err=True)
    return code


def guard(fn: F) -> F:
    """Turn errors into one clear line on stderr and an exit code (see the module docstring)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, ClickException):
            raise
        except KeyboardInterrupt:
            typer.echo(
                "interrupted: everything written so far is intact; re-run the same command to "
                "resume", err=True,
            )
            raise typer.Exit(130) from None
        except Exception as e:
            code, _ = classify(e)
            if code != 2 and debug_enabled():
                raise
            raise typer.Exit(report_error(e)) from None

    return wrapper  # type: ignore[return-value]


def warn(msg: str) -> None:
    """One warning line on stderr."""
    typer.echo(f"warning: {one_line(msg)}", err=True)


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def cap_workers(workers: int) -> int:
    """``workers``, capped at the usable cores (with a warning when capped)."""
    cores = available_cores()
    if workers > cores:
        warn(f"--workers {workers} is more than the {cores} usable cores: using {cores} "
             "(more processes than cores only slows the work down)")
        return cores
    return workers


def human_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:,.0f} {unit}" if unit == "B" else f"{n:,.1f} {unit}"
        n /= 1000
    return f"{n:.1f} PB"  # pragma: no cover


def _existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_disk_space(out: Path, needed_bytes: float, *, force: bool, what: str) -> None:
    """Refuse (with the estimate) when ``needed_bytes`` exceeds the free space under ``out``."""
    try:
        free = shutil.disk_usage(_existing_ancestor(out)).free
    except OSError:  # pragma: no cover - cannot tell: do not block
        return
    if needed_bytes > free:
        msg = (f"{what} needs about {human_bytes(needed_bytes)} but {_existing_ancestor(out)} "
               f"has {human_bytes(free)} free; reduce the size, choose another --out, or pass "
               "--force to start anyway (it stops with a clear error when the disk is full, and "
               "resumes after you free space)")
        if not force:
            raise DiskSpaceError(msg)
        warn(msg.split(";")[0] + " — going on (--force)")


def refuse_existing_file(path: Path, force: bool, what: str = "file") -> None:
    """Raise unless ``path`` does not exist, or ``force`` (then it is replaced atomically)."""
    if path.is_dir():
        raise OutputExistsError(f"{path} is a directory; --out must name a {what}")
    if path.exists() and not force:
        raise OutputExistsError(
            f"{what} {path} already exists; pass --force to replace it, or choose another --out"
        )


def refuse_nonempty_dir(path: Path, force: bool, what: str = "output directory") -> None:
    """Raise unless ``path`` is absent or empty, or ``force`` (then files in it are replaced)."""
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"{what} {path} exists and is not a directory")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise OutputExistsError(
            f"{what} {path} is not empty (an earlier run?); pass --force to replace its files, "
            "or choose another --out"
        )


@contextlib.contextmanager
def new_output_dir(folder: Path) -> Iterator[Path]:
    """:func:`check_writable_dir` for a run's output folder; when the run then fails, a folder
    this call created is removed again if nothing was written into it (a refused run leaves no
    empty ``--out`` behind)."""
    created = not folder.exists()
    check_writable_dir(folder)
    try:
        yield folder
    except BaseException:
        if created and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
        raise


def check_writable_dir(folder: Path) -> None:
    """Create ``folder`` if needed and make sure a file can be written there (before the work)."""
    import tempfile

    folder = folder if str(folder) else Path(".")
    if folder.exists() and not folder.is_dir():
        raise ConfigError(
            f"cannot write into {folder}: it is a file, not a directory; choose another --out"
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as e:
        raise ConfigError(
            f"cannot write into {folder} ({e.strerror or e}); choose another --out or fix the "
            "folder's permissions"
        ) from None


ForceOpt = Annotated[
    bool, typer.Option("--force", help="Replace existing outputs / skip the disk-space check.")
]
ModelDirOpt = Annotated[
    Path | None,
    typer.Option("--model-dir", help="Folder searched first for the robot's model files (its "
                 "profile's [models] names, e.g. panda_sca.npz); the models bundled with the "
                 "package are used for any it lacks. Default: the bundled models."),
]


def check_model_dir(model_dir: Path | None) -> Path | None:
    """``model_dir`` unchanged, or a one-line :class:`ConfigError` when it is given but is not
    a folder (a typo must not silently fall back to the bundled models)."""
    if model_dir is not None and not model_dir.is_dir():
        what = "a file" if model_dir.exists() else "not found"
        raise ConfigError(f"--model-dir {model_dir}: {what}; give the folder holding the model "
                          "files, or leave --model-dir out to use the bundled models")
    return model_dir


def _bundled_names() -> str:
    from boundary_learn.robot.profile import bundled_profiles

    return ", ".join(bundled_profiles())


RobotOpt = Annotated[
    str | None,
    typer.Option(
        "--robot",
        help=f"Bundled robot profile: {_bundled_names()} (default panda, or the robot a given "
        "model/dataset was made for). One of --robot, --profile, --urdf.",
    ),
]
ProfileOpt = Annotated[
    Path | None,
    typer.Option(
        "--profile",
        help="Robot profile file (TOML: URDF/SRDF, limits, home, model names; write one with "
        "`boundary-learn robot init --urdf X --out FILE`).",
    ),
]
UrdfOpt = Annotated[
    Path | None,
    typer.Option("--urdf", help="URDF file of another robot (meshes resolved); defaults for "
                 "everything a profile would set."),
]
SrdfOpt = Annotated[
    Path | None,
    typer.Option("--srdf", help="SRDF with disable_collisions; replaces the profile's (default: "
                 "the profile's, or pairs computed from the geometry)."),
]


def robot_options_given(robot: str | None, profile: Path | None, urdf: Path | None) -> bool:
    """Whether any of --robot / --profile / --urdf was given."""
    return robot is not None or profile is not None or urdf is not None


def _check_robot_options(robot: str | None, profile: Path | None, urdf: Path | None) -> None:
    given = [f"{o} {v}" for o, v in (("--robot", robot), ("--profile", profile), ("--urdf", urdf))
             if v is not None]
    if len(given) > 1:
        raise ConfigError(
            f"give one of --robot NAME, --profile FILE or --urdf PATH [--srdf PATH], not "
            f"{' and '.join(given)} (a profile names its URDF; bundled: {_bundled_names()})"
        )


def profile_from_options(robot: str | None, profile: Path | None, urdf: Path | None,
                         srdf: Path | None, *, default: str = "panda") -> Any:
    """The :class:`~boundary_learn.robot.profile.RobotProfile` the robot options name, without
    reading the robot (``--urdf``: a profile with defaults everywhere; the URDF is read later)."""
    from boundary_learn.robot.profile import RobotProfile, resolve_profile

    _check_robot_options(robot, profile, urdf)
    if srdf is not None and not Path(srdf).is_file():
        from boundary_learn.errors import SrdfError
        from boundary_learn.robot.profile import missing_file_message

        raise SrdfError(missing_file_message("SRDF", srdf))
    if urdf is not None:
        return RobotProfile.from_urdf(urdf, srdf)
    return resolve_profile(robot or default, profile=profile, srdf=srdf)


def robot_from_options(robot: str | None, profile: Path | None, urdf: Path | None,
                       srdf: Path | None, *, default: str = "panda") -> tuple[Any, Any]:
    """``(RobotProfile, RobotModel)`` for the CLI's robot options.

    Precedence and rules (see :func:`boundary_learn.robot.profile.resolve_profile`): at most one
    of ``--robot NAME`` (a bundled profile), ``--profile FILE`` and ``--urdf PATH`` (a profile
    with defaults everywhere); ``--srdf`` replaces the chosen profile's SRDF; none given → the
    bundled profile ``default``. Conflicting options, an unknown robot, a missing or malformed
    file → a :class:`~boundary_learn.errors.BoundaryLearnError` (one line, exit code 2).
    """
    prof = profile_from_options(robot, profile, urdf, srdf, default=default)
    return prof, prof.robot()


def robot_for_artifact(stored: dict[str, Any], robot: str | None, profile: Path | None,
                       urdf: Path | None, srdf: Path | None, *, what: str,
                       dataset_dir: Path | None = None,
                       check: Callable[[Any], None] | None = None) -> tuple[Any, Any]:
    """``(RobotProfile, RobotModel)`` for a command that reads a model or dataset made for the
    robot ``stored`` (its ``identity()``): the robot options when given, else the bundled profile
    of the stored robot's name; then checked against ``stored`` (URDF hash, joint order), or by
    ``check(model)`` when given (a model file's own check).

    ``dataset_dir``: a dataset sampled from a URDF without SRDF keeps the pairs it computed in
    ``DIR/robot.srdf``; a profile without SRDF uses that file (same allowed pairs)."""
    from boundary_learn.dataset import check_robot
    from boundary_learn.robot.profile import bundled_profiles

    name = str(stored.get("name"))
    if not robot_options_given(robot, profile, urdf):
        if name not in bundled_profiles():
            raise ConfigError(
                f"{what} was made for robot {name!r}, which is not a bundled robot "
                f"({_bundled_names()}); pass its --profile FILE or --urdf PATH [--srdf PATH]"
            )
        robot = name
    prof = profile_from_options(robot, profile, urdf, srdf)
    if prof.srdf is None and dataset_dir is not None and (dataset_dir / "robot.srdf").is_file():
        prof = prof.with_srdf(dataset_dir / "robot.srdf")
    model = prof.robot()
    if check is not None:
        check(model)
    else:
        check_robot(stored, model.identity(), what=what)
    return prof, model


def print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


# ------------------------------------------------------------------ plant variants (issue 20)
PayloadKgOpt = Annotated[float, typer.Option(
    "--payload-kg", help="Unmodelled payload on the end effector (kg; the controller's model "
    "does not know it).")]
PayloadComOpt = Annotated[tuple[float, float, float], typer.Option(
    "--payload-com", help="Payload centre of mass in the end-effector frame (m).")]
MassScaleOpt = Annotated[float, typer.Option(
    "--mass-scale", help="Factor on every link's mass and inertia in the plant (1.1: the real "
    "arm is 10 % heavier than its model).")]
FrictionViscousOpt = Annotated[float, typer.Option(
    "--friction-viscous", help="Viscous joint friction in the plant (N·m·s/rad).")]
FrictionCoulombOpt = Annotated[float, typer.Option(
    "--friction-coulomb", help="Coulomb joint friction in the plant (N·m).")]
QNoiseOpt = Annotated[float, typer.Option(
    "--q-noise", help="σ of the noise on the measured q (rad).")]
QdNoiseOpt = Annotated[float, typer.Option(
    "--qd-noise", help="σ of the noise on the measured q̇ (rad/s).")]
ControlPeriodOpt = Annotated[float, typer.Option(
    "--control-period", help="Time between commands (s; whole 1-ms plant ticks; the plant "
    "holds the command in between).")]
ControlJitterOpt = Annotated[float, typer.Option(
    "--control-jitter", help="Each control period lengthened by up to this (s, uniform over "
    "whole ticks).")]
ObserverGainOpt = Annotated[float | None, typer.Option(
    "--observer-gain", help="Give the controller a momentum observer's estimate of the "
    "unmodelled torque, bandwidth K_O (s⁻¹; 50 is a good start).")]
KnownPushOpt = Annotated[bool, typer.Option(
    "--known-push/--unknown-push", help="Tell the controller JᵀF of the push (a wrist force "
    "sensor); --unknown-push leaves it to the observer.")]


def plant_variant_from_options(payload_kg: float, payload_com: tuple[float, float, float],
                               mass_scale: float, friction_viscous: float,
                               friction_coulomb: float, q_noise: float, qd_noise: float,
                               control_period: float, control_jitter: float) -> Any:
    """The :class:`~boundary_learn.simulation.variants.PlantVariant` of the plant options
    (ConfigError naming the option for a bad value)."""
    from boundary_learn.simulation.variants import PlantVariant

    return PlantVariant(payload_kg=payload_kg, payload_com_m=payload_com,
                        mass_scale=mass_scale, friction_viscous_Nms=friction_viscous,
                        friction_coulomb_Nm=friction_coulomb, q_noise_rad=q_noise,
                        qd_noise_rad_s=qd_noise, control_period_s=control_period,
                        control_jitter_s=control_jitter)

"""The run specification: everything one simulated run needs, as one typed object.

A :class:`RunSpec` is built once where a run is asked for (the CLI's options, a test, the
report, a campaign episode) and passed unchanged to :func:`~boundary_learn.simulation.runner.
simulate` / :func:`~boundary_learn.simulation.runner.build_run`: the robot travels as its
:class:`~boundary_learn.robot.profile.RobotProfile` object (and the already built
:class:`~boundary_learn.robot.model.RobotModel`), the model files as paths, the plant as a
:class:`~boundary_learn.simulation.variants.PlantVariant`, the constraints as registry names with
their configs (:class:`ConstraintSpec`) — never as option strings to be resolved again.

Constraints: a run's controller gets the scenario's constraints (``Scenario.constraints``,
names of the control registry, :data:`boundary_learn.control.CONSTRAINTS`), the arm-limit rows
of the profile's :class:`~boundary_learn.robot.limits.ArmLimits` when ``arm_limits`` is on
(``joint_velocity``, ``joint_acceleration``, ``torque_rate``, each where the profile knows the
limit), and every :class:`ConstraintSpec` of ``RunSpec.constraints``: any registered name,
a user's included (import its module first; ``--plugin FILE`` on the CLI), e.g. the
``ee_floor`` example of ``docs/constraints.md``::

    simulate(RunSpec(scenario, constraints=(ConstraintSpec.parse("ee_floor:z_min=0.3"),)))
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from boundary_learn.errors import ConfigError
from boundary_learn.simulation.models import DEFAULT_MODEL_DIR
from boundary_learn.simulation.scenarios import Scenario
from boundary_learn.simulation.variants import PlantVariant

if TYPE_CHECKING:
    from boundary_learn.control.config import ControllerConfig
    from boundary_learn.robot.model import RobotModel
    from boundary_learn.robot.profile import RobotProfile
    from boundary_learn.simulation.ground_truth import GroundTruth

__all__ = ["ARM_LIMIT_CONSTRAINTS", "ConstraintSpec", "RunSpec", "check_constraints",
           "controller_constraints", "load_plugins", "plugin_fingerprint", "profile_for",
           "run_spec"]

#: The controller's built-in constraint order (the rows of the QP come in this order, hard
#: before soft within it; other names follow in the order given): C1, the joint-velocity CBF,
#: C2, C3, the joint-acceleration rows, C4, the torque-rate box.
BUILTIN_ORDER = ("joint_limits", "joint_velocity", "self_collision", "external_collision",
                 "joint_acceleration", "singularity", "torque_rate")

#: The rows ``RunSpec.arm_limits`` adds from the profile's arm limits (where finite).
ARM_LIMIT_CONSTRAINTS = ("joint_velocity", "joint_acceleration", "torque_rate")


def _parse_value(text: str) -> Any:
    """A config value from ``key=value`` text: a number, true/false, none, a comma-free tuple
    ``a/b/c`` of numbers, else the text itself."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    if "/" in text:
        return tuple(_parse_value(p) for p in text.split("/"))
    try:
        v = float(text)
    except ValueError:
        return text.strip()
    return int(v) if v.is_integer() and "." not in text and "e" not in low else v


@dataclass(frozen=True)
class ConstraintSpec:
    """One registered constraint of a run, with overrides of its config fields.

    Attributes:
        name: its registry name (``boundary_learn.control.CONSTRAINTS``), e.g. ``floor``.
        config: {field: value} of its config dataclass (``ConstraintConfig.describe()`` lists
            them with their units); empty: the defaults (and the profile's ``[workspace]`` for
            ``floor``).
    """

    name: str
    config: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def parse(cls, text: str) -> ConstraintSpec:
        """``NAME[:key=value[,key=value…]]`` (the CLI's ``--constraint``); a tuple value is
        written ``a/b/c``. Raises :class:`ConfigError` for malformed text."""
        name, _, rest = text.partition(":")
        name = name.strip()
        if not name:
            raise ConfigError(f"--constraint {text!r}: give NAME[:key=value,...]")
        cfg: dict[str, Any] = {}
        for item in filter(None, (s.strip() for s in rest.split(","))):
            key, eq, value = item.partition("=")
            if not eq or not key.strip():
                raise ConfigError(f"--constraint {text!r}: {item!r} is not key=value")
            cfg[key.strip()] = _parse_value(value)
        return cls(name, cfg)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "config": dict(self.config)}


@dataclass(frozen=True)
class RunSpec:
    """Everything one simulated run needs (see the module docstring).

    Attributes:
        scenario: what is run (:func:`~boundary_learn.simulation.scenarios.get_scenario`).
        profile: the robot's :class:`~boundary_learn.robot.profile.RobotProfile`, or a bundled
            profile's name (None: the bundled one named by ``robot`` or ``scenario.robot``,
            :func:`profile_for`; :meth:`resolved` makes it the object).
        robot: the profile's :class:`~boundary_learn.robot.model.RobotModel` (None: built from
            the profile; pass it to reuse it).
        model_dir: folder searched first for the profile's model files (``[models]``; only
            the needed ones), the bundled models for any it lacks (None: the bundled ones).
        sca_model, jsdf_model: model files to use instead of ``model_dir``'s.
        sca_form: ``"classification"`` (paper), ``"distance"`` or ``"pairwise"``.
        plant: ``"mujoco"`` or ``"pinocchio"``.
        variant: how the plant and the sensors differ from the controller's model (nominal by
            default; recorded as ``plant_variant``).
        config: a :class:`~boundary_learn.control.ControllerConfig` (default: the package's,
            with ε_SA = ``scenario.sa_floor``, the scenario's damping and the models' margins).
        constraints: registered constraints added to the scenario's (:class:`ConstraintSpec`),
            or overrides of the config of one the scenario already has.
        evaluator: back-end of the learned models, ``"numpy"`` or ``"c"`` (generated C).
        observer_gain: K_O (s⁻¹) of a momentum observer whose estimate the controller gets as
            τ_ext (None: ``external_torque_estimate`` decides).
        external_torque_estimate: τ_ext = JᵀF of the known push (a wrist force sensor); False:
            the controller assumes none (or only the observer's).
        arm_limits: give the controller the arm's velocity, acceleration and torque-rate
            limits as QP rows (the plant checks every limit either way).
        ground_truth: an already built exact-geometry
            :class:`~boundary_learn.simulation.ground_truth.GroundTruth` (speed).
        log_every: log every this many plant ticks (10 → 10 ms); the checks use every tick.
    """

    scenario: Scenario
    profile: RobotProfile | str | None = None
    robot: RobotModel | None = None
    model_dir: str | Path | None = DEFAULT_MODEL_DIR
    sca_model: str | Path | None = None
    jsdf_model: str | Path | None = None
    sca_form: str = "classification"
    plant: str = "mujoco"
    variant: PlantVariant | None = None
    config: ControllerConfig | None = None
    constraints: tuple[ConstraintSpec, ...] = ()
    evaluator: str = "numpy"
    observer_gain: float | None = None
    external_torque_estimate: bool = True
    arm_limits: bool = True
    ground_truth: GroundTruth | None = None
    log_every: int = 10

    def __post_init__(self) -> None:
        if isinstance(self.constraints, (str, ConstraintSpec)):
            raise ConfigError("RunSpec.constraints is a tuple of ConstraintSpec")
        object.__setattr__(self, "constraints", tuple(
            c if isinstance(c, ConstraintSpec) else ConstraintSpec.parse(str(c))
            for c in self.constraints))
        if self.log_every < 1:
            raise ConfigError(f"log_every must be >= 1, got {self.log_every}")
        if self.observer_gain is not None and not self.observer_gain > 0:
            raise ConfigError(f"observer_gain must be > 0 s⁻¹, got {self.observer_gain}")

    def resolved(self) -> RunSpec:
        """The same spec with ``robot`` and ``profile`` filled in (resolved once)."""
        if self.robot is not None and self.profile is not None and not isinstance(
                self.profile, str):
            return self
        robot, prof = profile_for(self.robot, self.profile, self.scenario)
        return dataclasses.replace(self, robot=robot, profile=prof)

    def constraint_names(self) -> tuple[str, ...]:
        """The scenario's constraints (sorted: a set has no order) and the added ones (in the
        order given), without the arm-limit rows (these depend on the profile:
        :func:`controller_constraints`)."""
        return tuple(dict.fromkeys([*sorted(self.scenario.constraints),
                                    *(c.name for c in self.constraints)]))

    def constraint_configs(self) -> dict[str, dict[str, Any]]:
        """{name: config overrides} of the added constraints (later ones win)."""
        out: dict[str, dict[str, Any]] = {}
        for c in self.constraints:
            out.setdefault(c.name, {}).update(c.config)
        return out


def run_spec(run: RunSpec | Scenario, /, **options: Any) -> RunSpec:
    """``run`` itself (a :class:`RunSpec`, with ``options`` replaced) or a new spec for the
    scenario ``run`` with ``options`` (:class:`RunSpec`'s fields)."""
    if isinstance(run, RunSpec):
        return dataclasses.replace(run, **options) if options else run
    if not isinstance(run, Scenario):
        raise TypeError(f"simulate needs a RunSpec or a Scenario, got {type(run).__name__}")
    return RunSpec(run, **options)


def load_plugins(plugins: Iterable[str] | None) -> list[Any]:
    """Import every plugin (a ``.py`` file by path, else a module name) and return the modules;
    a file is registered in ``sys.modules`` under its stem (imported once per process, so that
    worker processes and pickles find it). Raises :class:`ConfigError` naming the plugin for
    any failure (a missing file, the plugin's own exception in one line)."""
    out = []
    for p in plugins or ():
        path = Path(p)
        try:
            if p.endswith(".py") or path.is_file():
                if not path.is_file():
                    raise ConfigError(f"--plugin {p}: no such file")
                name = path.stem
                known = sys.modules.get(name)
                if known is not None and getattr(known, "__file__", None) == str(path.resolve()):
                    out.append(known)
                    continue
                spec = importlib.util.spec_from_file_location(name, path.resolve())
                if spec is None or spec.loader is None:
                    raise ConfigError(f"--plugin {p}: not a Python module")
                mod = importlib.util.module_from_spec(spec)
                sys.modules[name] = mod
                spec.loader.exec_module(mod)
            else:
                mod = importlib.import_module(p)
        except ConfigError:
            raise
        except Exception as e:  # the plugin's own error, named, in one line
            sys.modules.pop(path.stem, None)
            first = str(e).splitlines()[0] if str(e) else ""
            raise ConfigError(f"--plugin {p}: importing it failed: {type(e).__name__}: "
                              f"{first}") from None
        out.append(mod)
    return out


def plugin_fingerprint(plugins: Iterable[str]) -> dict[str, str]:
    """{plugin: sha256 of its file}, keyed by the file's name (a module: by its name, hashing
    its source file where it has one), so that a changed plugin is a different campaign and a
    moved one is not."""
    out = {}
    for p in plugins:
        path, key = Path(p), Path(p).name
        if not path.is_file():
            mod = sys.modules.get(p)
            f = getattr(mod, "__file__", None)
            path, key = (Path(f) if f else path), p
        out[key] = (hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file()
                    else f"module {p}")
    return out


def check_constraints(specs: Iterable[ConstraintSpec]) -> None:
    """Check each spec's name against the control registry (after the plugins were imported)
    and each config field against its config dataclass, so that a typo fails before anything
    runs. Raises :class:`ConfigError` listing what there is."""
    from boundary_learn.control.constraints.registry import CONSTRAINTS

    for s in specs:
        if s.name not in CONSTRAINTS:
            raise ConfigError(f"--constraint {s.name}: no constraint is registered under that "
                              f"name; registered: {', '.join(sorted(CONSTRAINTS))} (one of your "
                              "own: --plugin FILE.py first)")
        cls = CONSTRAINTS[s.name].config
        known = set(getattr(cls, "__dataclass_fields__", {}))
        stray = sorted(set(s.config) - known)
        if stray:
            raise ConfigError(f"--constraint {s.name}: unknown field(s) {', '.join(stray)}; "
                              f"{cls.__name__} has {', '.join(sorted(known)) or 'no fields'}")


def controller_constraints(names: Iterable[str], *, velocity: Any = None,
                           acceleration: Any = None, torque_rate: Any = None
                           ) -> tuple[str, ...]:
    """The controller's constraint names, in :data:`BUILTIN_ORDER` then as given: ``names``
    plus the arm-limit rows whose limits are given (finite somewhere; the velocity CBF whenever
    ``velocity`` is given). Raises :class:`ConfigError` for a name no constraint is registered
    under (listing the registered ones; a user's constraint module must be imported first)."""
    from boundary_learn.control.constraints.registry import CONSTRAINTS, finite_any

    wanted = list(dict.fromkeys(names))
    unknown = [n for n in wanted if n not in CONSTRAINTS]
    if unknown:
        raise ConfigError(f"unknown constraint(s) {', '.join(map(repr, unknown))}; registered: "
                          f"{', '.join(sorted(CONSTRAINTS))} (a constraint of your own: import "
                          "its module first, `--plugin FILE.py` on the command line)")
    if velocity is not None:
        wanted.append("joint_velocity")
    if finite_any(acceleration):
        wanted.append("joint_acceleration")
    if finite_any(torque_rate):
        wanted.append("torque_rate")
    wanted = list(dict.fromkeys(wanted))
    first = [n for n in BUILTIN_ORDER if n in wanted]
    return (*first, *(n for n in wanted if n not in BUILTIN_ORDER))


def profile_for(robot: RobotModel | None = None, profile: RobotProfile | str | None = None,
                scenario: Scenario | None = None) -> tuple[RobotModel, RobotProfile]:
    """(robot, profile) of a run: ``profile`` (a profile or a bundled name) if given; else the
    bundled profile named like ``robot`` (or, without a robot, like the scenario's
    ``robot``; the CLI default without either); a robot with no bundled profile gets a bare
    profile (URDF limits, default model names ``<name>_<kind>.npz``)."""
    from boundary_learn.errors import ConfigError
    from boundary_learn.robot.profile import RobotProfile, bundled_profiles, resolve_profile

    if isinstance(profile, str):
        profile = RobotProfile.bundled(profile)
    if profile is None:
        name = robot.name if robot is not None else (scenario.robot if scenario else "")
        if name in bundled_profiles():
            profile = RobotProfile.bundled(name)
        elif robot is not None:
            profile = RobotProfile(name=robot.name, urdf=str(robot.urdf_path))
        elif name:
            raise ConfigError(f"scenario {scenario.name if scenario else ''!r} was placed on "
                              f"robot {name!r}, which is not bundled: pass its profile")
        else:
            profile = resolve_profile()
    return (robot or profile.robot()), profile

"""Scenarios: the types and the registry (the scenarios themselves are one file each beside
this one, :mod:`boundary_learn.simulation.scenarios`).

A scenario is a *type* (:class:`ScenarioType`: what it shows, its constraints, durations, force
schedule, damping, its default geometry and its claims; registered with
:func:`register_scenario`) placed on a robot by that robot's profile (``[scenarios.<name>]`` of
``boundary_learn/robot/profiles/<robot>.toml``: attractor x*, start x0/q0, spheres, C4 floor, …;
:meth:`~boundary_learn.robot.profile.RobotProfile.scenario_overrides`). q0 defaults to the
profile's home pose. A profile without a table for a scenario gets
:func:`default_scenario_geometry` (derived from the arm's home pose and reach).

Every scenario names its constraints; ``without_constraints()`` drops the scenario's *featured*
constraints (C2 self-collision, C3 external collision, C4 singularity) and keeps C1 joint limits
(a real arm has joint stops; the paper's "without SCA" comparisons keep JL too).

Units: m, s, N, rad. The DS is the paper's f(x) = 2P(x − x*) with P = −25·I, i.e. K = 50 s⁻¹.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.errors import ConfigError

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel
    from boundary_learn.robot.profile import RobotProfile

#: The paper's four constraints C1–C4 (names of the control registry,
#: :data:`boundary_learn.control.CONSTRAINTS`, where every constraint a scenario or a run may
#: name is registered: ``floor``, a user's own, …).
PAPER_CONSTRAINTS = ("joint_limits", "self_collision", "external_collision", "singularity")


@dataclass(frozen=True)
class ForcePulse:
    """A constant world-frame force ``force`` (N, (3,)) on the EE for t ∈ [start, end) (s)."""

    start: float
    end: float
    force: tuple[float, float, float]


@dataclass(frozen=True)
class ForceSchedule:
    """Piecewise-constant external force on the end effector (sum of overlapping pulses;
    with ``max_norm`` (N) the sum's magnitude is capped at it, direction kept — the campaign's
    "pushes up to X N" bounds the force the arm feels, not each pulse alone)."""

    pulses: tuple[ForcePulse, ...] = ()
    max_norm: float | None = None

    def at(self, t: float) -> np.ndarray:
        """(3,) force (N) at time t (s)."""
        f = np.zeros(3)
        for p in self.pulses:
            if p.start <= t < p.end:
                f += np.asarray(p.force, dtype=float)
        if self.max_norm is not None:
            nrm = float(np.sqrt(f @ f))
            if nrm > self.max_norm:
                f *= self.max_norm / nrm
        return f

    def scaled_in_time(self, factor: float) -> ForceSchedule:
        """Same pulses with every time multiplied by ``factor`` (for shortened runs)."""
        return ForceSchedule(tuple(ForcePulse(p.start * factor, p.end * factor, p.force)
                                   for p in self.pulses), self.max_norm)


def random_pushes(duration: float, *, max_force: float = 15.0, period: float = 1.0,
                  push_duration: tuple[float, float] = (0.15, 0.4), seed: int = 0,
                  start: float = 0.3) -> ForceSchedule:
    """Random bounded pushes: one every ``period`` s from ``start``, uniform random direction,
    magnitude uniform in [max_force/3, max_force] N, length uniform in ``push_duration`` s."""
    rng = np.random.default_rng(seed)
    pulses = []
    t = start
    while t < duration:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        mag = rng.uniform(max_force / 3.0, max_force)
        length = rng.uniform(*push_duration)
        f = tuple(float(v) for v in d * mag)
        pulses.append(ForcePulse(float(t), float(min(t + length, duration)), f))  # type: ignore[arg-type]
        t += period
    return ForceSchedule(tuple(pulses))


#: Longest simulated run (s): one hour of 1-kHz steps (3.6 M steps; the log, the per-step checks
#: and the wall time grow with it). Split longer experiments into several runs.
MAX_DURATION_S = 3600.0


def check_duration(duration_s: float, what: str = "--duration") -> float:
    """``duration_s`` as a float, or a one-line :class:`ConfigError` unless it is a finite number
    of seconds in (0, :data:`MAX_DURATION_S`]."""
    import math

    try:
        d = float(duration_s)
    except (TypeError, ValueError):
        d = math.nan
    if not math.isfinite(d) or not 0 < d <= MAX_DURATION_S:
        raise ConfigError(f"{what} must be > 0 s, finite and at most {MAX_DURATION_S:g} s, "
                          f"got {duration_s} (a simulated hour is 3.6 M control steps; split "
                          "longer runs)")
    return d


@dataclass(frozen=True)
class Scenario:
    """One simulated experiment.

    Attributes:
        name: CLI name.
        description: one line, what the paper shows with it.
        duration_s: simulated time (s).
        x_star: (3,) DS attractor (m).
        ds_gain: K (s⁻¹) of f(x) = −K(x − x*) (paper: 50).
        max_speed: cap on ‖f‖ (m/s), see :mod:`.ds` (the paper's uncapped DS saturates the
            Panda's torques); ``inf`` for the paper's DS.
        damping: λ (N·s/m) of the passive law, D = λI (all eigenvalues equal). With λ = 80
            the task stiffness is λK = 4000 N/m and a 10 N push moves the EE 2.5 mm; the
            perturbation scenarios use a softer λ so that the pushes matter.
        obstacles: ((centre (3,) m, radius m), …) spheres.
        forces: external force schedule on the EE.
        constraints: the controller's constraints: names of the control registry
            (:data:`boundary_learn.control.CONSTRAINTS`; the paper's are
            :data:`PAPER_CONSTRAINTS`, the campaign adds ``floor``). The arm-limit rows come
            from the run (:class:`~boundary_learn.simulation.spec.RunSpec` ``arm_limits``).
        q0: (n,) initial joint positions (rad; the profile's home pose unless its table sets
            ``q0``); or ``x0`` to solve for them by IK from q0.
        x0: optional EE position (m) to start at (IK from ``q0``).
        eca_links: links constrained by C3 (None = all JSDF links).
        sa_floor: C4's MI floor ε_SA (m³), from the profile (the paper: 0.1 on the Panda; an
            arm's MI scales with the cube of its size, so every arm has its own).
        quick_duration_s: duration used by the quick report.
        constrained: False for the "--no-constraints" variant.
        robot: name of the profile the geometry came from ("" for a hand-made scenario).
    """

    name: str
    description: str
    duration_s: float
    x_star: tuple[float, float, float]
    ds_gain: float = 50.0
    max_speed: float = 0.5
    damping: float = 80.0
    obstacles: tuple[tuple[tuple[float, float, float], float], ...] = ()
    forces: ForceSchedule = field(default_factory=ForceSchedule)
    constraints: frozenset[str] = frozenset({"joint_limits"})
    q0: tuple[float, ...] = ()
    x0: tuple[float, float, float] | None = None
    eca_links: tuple[str, ...] | None = None
    sa_floor: float = 0.1
    quick_duration_s: float = 1.0
    constrained: bool = True
    robot: str = ""

    def without_constraints(self) -> Scenario:
        """The comparison run: featured constraints removed, joint limits kept."""
        return dataclasses.replace(self, constraints=frozenset({"joint_limits"}),
                                   constrained=False)

    def with_duration(self, duration_s: float) -> Scenario:
        """Same scenario for ``duration_s`` s (force pulses scaled in time only for a type with
        ``scale_forces_with_duration``: ``perturb``)."""
        check_duration(duration_s, "duration")
        forces = self.forces
        typ = SCENARIO_TYPES.get(self.name)
        if typ is not None and typ.scale_forces_with_duration:
            forces = self.forces.scaled_in_time(duration_s / self.duration_s)
        return dataclasses.replace(self, duration_s=float(duration_s), forces=forces)

    def label(self) -> str:
        return f"{self.name} ({'with' if self.constrained else 'without'} constraints)"


@dataclass(frozen=True)
class ScenarioType:
    """What a scenario shows, independent of the robot it runs on.

    Attributes:
        name: CLI name (``--scenario``).
        description: one line.
        duration_s, quick_duration_s: simulated time of the full / quick report (s).
        constraints: the controller's constraints (of :data:`PAPER_CONSTRAINTS`).
        forces: external force schedule on the EE (world frame, N).
        damping: λ (N·s/m) of the passive law unless the profile sets ``damping``.
        sa_floor: C4's MI floor (m³) unless the profile sets ``sa_floor``.
        needs: the geometry keys the scenario cannot run without (``x_star``; ``obstacles``
            for the sphere scenarios).
        geometry: ``geometry(robot, home, p) → {x_star, x0, obstacles, …}``: the default
            geometry on an arm whose profile has no ``[scenarios.<name>]`` table, from its home
            pose ``home`` (rad) and the EE position there ``p`` (m, base frame); see
            :func:`default_scenario_geometry`.
        claims: ``claims(on, off, add)``: the paper's claims for this scenario, from the with
            (``on``) and without (``off``) constraint metrics, each recorded with
            ``add(claim, ours, passed)`` (helpers in :mod:`boundary_learn.simulation.claims`);
            the report adds the joint-limit claim every scenario shares.
        scale_forces_with_duration: a shorter (quick) run compresses the force schedule in time
            instead of cutting it off.
    """

    name: str
    description: str
    duration_s: float
    quick_duration_s: float
    constraints: frozenset[str]
    forces: ForceSchedule = field(default_factory=ForceSchedule)
    damping: float = 80.0
    sa_floor: float = 0.1
    needs: tuple[str, ...] = ("x_star",)
    geometry: Callable[[RobotModel, np.ndarray, np.ndarray], dict[str, Any]] | None = None
    claims: Callable[[dict[str, Any], dict[str, Any], Callable[[str, str, bool], None]],
                     None] | None = None
    scale_forces_with_duration: bool = False


#: The registered scenario types, in registration (= report) order: the files of
#: :mod:`boundary_learn.simulation.scenarios`, and any :func:`register_scenario` adds.
SCENARIO_TYPES: dict[str, ScenarioType] = {}

def register_scenario(typ: ScenarioType) -> ScenarioType:
    """Register a scenario type under ``typ.name`` (the one line a scenario file needs);
    returns it. Raises :class:`ConfigError` for a name already registered to another type."""
    old = SCENARIO_TYPES.get(typ.name)
    if old is not None and old != typ:
        raise ConfigError(f"scenario {typ.name!r} is already registered")
    SCENARIO_TYPES[typ.name] = typ
    return typ


#: Radius (m) of the spheres of :func:`default_scenario_geometry` (the paper's 10 cm ball).
DEFAULT_SPHERE_RADIUS_M = 0.10


def _profile(profile: RobotProfile | str | None) -> RobotProfile:
    from boundary_learn.robot.profile import RobotProfile, resolve_profile

    if isinstance(profile, RobotProfile):
        return profile
    return resolve_profile(profile)


def default_scenario_geometry(name: str, robot: RobotModel,
                              home: Sequence[float] | np.ndarray) -> dict[str, Any]:
    """A plausible geometry for scenario ``name`` on an arm whose profile has no
    ``[scenarios.<name>]`` table (e.g. one written by ``robot init``), from its home pose alone.

    With p = (pₓ, p_y, p_z) the EE position at ``home`` (m, base frame), ρ = ‖(pₓ, p_y)‖ its
    horizontal distance from the base axis and R_z(φ) the rotation about the base z axis:

    each scenario type's ``geometry`` (documented in its file), e.g.

    * ``sca-jl``: x* = (0, 0, p_z/2), on the base axis (inside the robot's base column);
    * ``eca-jl``, ``all``, ``perturb``: x* = R_z(−90°)·p (a quarter turn around the base) and a
      sphere of radius 0.1 m centred 6 cm above the midpoint of the chord from p to x*
      (:func:`quarter_turn_geometry`);
    * ``eca-perturbed``: x₀ = x* = p and a sphere 0.2 m beside the EE in −y (the push's
      direction), raised 5 cm;
    * ``sa-jl``: x₀ = p and x* = (−pₓ, −p_y, p_z) (through the base axis: the arm must fold
      over its base, where the position Jacobian loses rank).

    C4's floor (``sa-jl``, ``all``, ``perturb``) is half the manipulability √det(J Jᵀ) (m³, 3×n
    position Jacobian) at home; where home is (nearly) singular — MI below a fifth of its median
    m̃ over 256 seeded uniform configurations, e.g. an arm stretched straight up — it is m̃/2
    and the run starts below the floor (C4 then drives MI up). The claims of the report are not
    guaranteed for this geometry: write the profile's ``[scenarios.<name>]`` table for a
    checked setup.
    """
    from boundary_learn.control import PinocchioDynamics, manipulability

    if name not in SCENARIO_TYPES:
        raise ConfigError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIO_TYPES)}")
    q = np.asarray(home, dtype=float)
    p = np.asarray(robot.fk(q, [robot.end_effector])[0][:3, 3], dtype=float)
    typ = SCENARIO_TYPES[name]
    if typ.geometry is None:
        raise ConfigError(f"scenario {name!r} has no default geometry: give the profile a "
                          f"[scenarios.{name}] table")
    out = dict(typ.geometry(robot, q, p))
    if SCENARIO_TYPES[name].constraints >= {"singularity"}:
        dyn = PinocchioDynamics.from_robot(robot, second_order=False)
        typical = np.median([manipulability(dyn.frame_jacobian(x)[:3])
                             for x in robot.sample_uniform(np.random.default_rng(0), 256)])
        mi_home = float(manipulability(dyn.frame_jacobian(q)[:3]))
        out["sa_floor"] = 0.5 * (mi_home if mi_home >= 0.2 * typical else float(typical))
    return out


def get_scenario(name: str, profile: RobotProfile | str | None = None, *,
                 robot: RobotModel | None = None) -> Scenario:
    """Scenario ``name`` placed on a robot.

    Args:
        name: one of :data:`SCENARIO_NAMES`.
        profile: a :class:`~boundary_learn.robot.profile.RobotProfile`, a bundled robot name,
            or None (the CLI's default robot, see
            :func:`~boundary_learn.robot.profile.resolve_profile`).
        robot: the profile's :class:`~boundary_learn.robot.model.RobotModel` (built from the
            profile when not given).

    The geometry is the profile's ``[scenarios.<name>]`` table; without one,
    :func:`default_scenario_geometry`. q0 defaults to the profile's home pose.

    Raises :class:`ConfigError` for an unknown name and for a table that does not fit the robot.
    """
    try:
        typ = SCENARIO_TYPES[name]
    except KeyError:
        raise ConfigError(
            f"unknown scenario {name!r}; choose one of {', '.join(SCENARIO_TYPES)}"
        ) from None
    prof = _profile(profile)
    robot = robot or prof.robot()
    home = prof.home_q(robot)
    geo = prof.scenario_overrides(name)
    if not geo:
        geo = default_scenario_geometry(name, robot, home)
    missing = [k for k in typ.needs if k not in geo]
    if missing:
        raise ConfigError(f"profile {prof.name}: [scenarios.{name}] has no "
                          f"{' or '.join(missing)} (the {name} scenario needs "
                          f"{', '.join(typ.needs)}); add {', '.join(missing)} to that table")
    q0 = tuple(float(v) for v in geo.get("q0", home))
    if len(q0) != robot.n_joints:
        raise ConfigError(f"profile {prof.name}: scenarios.{name}.q0 has {len(q0)} values, the "
                          f"robot has {robot.n_joints} joints ({', '.join(robot.joint_names)})")
    if "eca_links" in geo:
        unknown = sorted(set(geo["eca_links"]) - set(robot.collision_links))
        if unknown:
            raise ConfigError(f"profile {prof.name}: scenarios.{name}.eca_links names links "
                              f"that are not collision links: {', '.join(unknown)}")
    kw: dict[str, Any] = {k: geo[k] for k in ("ds_gain", "max_speed", "x0", "eca_links")
                          if k in geo}
    return Scenario(
        name=typ.name,
        description=typ.description,
        duration_s=typ.duration_s,
        x_star=tuple(float(v) for v in geo["x_star"]),  # type: ignore[arg-type]
        damping=float(geo.get("damping", typ.damping)),
        obstacles=tuple(_obs(c, r) for c, r in geo.get("obstacles", ())),
        forces=typ.forces,
        constraints=typ.constraints,
        q0=q0,
        sa_floor=float(geo.get("sa_floor", typ.sa_floor)),
        quick_duration_s=typ.quick_duration_s,
        robot=prof.name,
        **kw,
    )


def scenarios_for(profile: RobotProfile | str | None = None, *,
                  robot: RobotModel | None = None) -> dict[str, Scenario]:
    """Every scenario type placed on ``profile``'s robot (see :func:`get_scenario`)."""
    prof = _profile(profile)
    robot = robot or prof.robot()
    return {n: get_scenario(n, prof, robot=robot) for n in SCENARIO_TYPES}


def v3(v: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """A 3-vector as a tuple of floats (m)."""
    return (float(v[0]), float(v[1]), float(v[2]))


def quarter_turn_geometry(robot: RobotModel, home: np.ndarray, p: np.ndarray
                          ) -> dict[str, Any]:
    """x* = R_z(−90°)·p (a quarter turn around the base) and a sphere of radius
    :data:`DEFAULT_SPHERE_RADIUS_M` centred 6 cm above the midpoint of the chord from p to x*
    (the default geometry of ``eca-jl``, ``all`` and ``perturb``)."""
    rz = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # R_z(−90°)
    x_star = rz @ p
    centre = 0.5 * (p + x_star) + np.array([0.0, 0.0, 0.06])
    return {"x_star": v3(x_star), "obstacles": ((v3(centre), DEFAULT_SPHERE_RADIUS_M),)}


def _obs(c: Sequence[float], r: float) -> tuple[tuple[float, float, float], float]:
    return ((float(c[0]), float(c[1]), float(c[2])), float(r))

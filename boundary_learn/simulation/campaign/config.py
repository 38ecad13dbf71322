"""What a campaign draws and runs (:class:`CampaignConfig`, its fingerprint), one drawn
:class:`Episode`, and the campaign's robot profile."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from boundary_learn.errors import BoundaryLearnError, ConfigError
from boundary_learn.simulation.scenarios import (
    Scenario,
)
from boundary_learn.simulation.spec import (
    ConstraintSpec,
    check_constraints,
    load_plugins,
    plugin_fingerprint,
)
from boundary_learn.simulation.variants import PlantVariant

if TYPE_CHECKING:
    from boundary_learn.robot.profile import RobotProfile

__all__ = ['AGGREGATE_KEYS', 'TARGET_KINDS', 'CampaignConfig', 'CampaignMismatchError', 'Episode']


#: Target kinds an episode draws from (uniformly).
TARGET_KINDS = ("inside_body", "behind_sphere", "workspace")


#: CampaignConfig fields an arm's profile may set in its ``[campaign]`` table (``robot init``
#: writes them, measured on the arm): they replace the config's values.
ARM_KEYS = ("start_self_margin_m", "start_sphere_margin_m", "start_mi_margin",
            "sphere_radius_m")


#: Keys of the aggregate object (``--json`` output, ``campaign.json["aggregate"]``).
AGGREGATE_KEYS = (
    "episodes", "true_self_collision_episodes", "sphere_penetration_episodes",
    "joint_limit_violation_episodes", "velocity_limit_violation_episodes",
    "acceleration_limit_violation_episodes", "torque_limit_violation_episodes",
    "torque_rate_violation_episodes", "reflex_episodes", "settled_episodes",
    "settled_fraction", "fallback_steps", "steps", "fallback_step_fraction",
    "fallback_episodes", "worst",
    # added with the floor constraint and the honest claims (issue 20)
    "floor_penetration_episodes", "hard_violation_episodes", "reached_target_episodes",
    "constrained_equilibrium_episodes", "feasible_target_episodes",
    "infeasible_target_episodes", "reached_feasible_target_episodes",
    "reached_feasible_target_fraction", "equilibrium_infeasible_target_episodes",
    "equilibrium_infeasible_target_fraction",
    # plant variants and the energy of the command (issue 20)
    "control_steps", "qp_positive_work_J", "fallback_positive_work_J",
    "non_dissipative_fallback_commands",
)


class CampaignMismatchError(BoundaryLearnError):
    """The output folder holds a different campaign (or something that is not a campaign)."""


@dataclass(frozen=True)
class CampaignConfig:
    """What a campaign draws and runs. Two runs with equal configs (``episodes`` and ``workers``
    aside) produce the same episodes; see :meth:`fingerprint`.

    Attributes:
        episodes: number of episodes (indices 0 … episodes − 1); ≥ 1.
        seed: campaign seed; episode i draws from ``SeedSequence([seed, i])``.
        duration_s: simulated time per episode (s); ≥ push_start_s + quiet_s + 0.1. Default
            10 s (pushes still end by ``push_window_end_s`` = 2.5 s, so the episodes are the
            5-s campaign's with a longer push-free tail). Measured with the 5-s default (seed
            0, episodes 0–64): only 9/65 settled; in 44 of the 56 others the EE was still moving
            (> 2 cm/s) in the last second — targets start ~1 m away and the EE averages
            0.2–0.35 m/s while it slides along spheres, the C4 manipulability floor and joint
            limits (λ = 20 N·s/m, DS capped at 0.5 m/s; behind a sphere, or at the MI floor for
            an ``inside_body`` target, the tangential pull is small), the other 12 had arrived
            but not yet damped their nullspace motion. Rerun for 12 s, 4 of 6 of those episodes
            came to rest after 6.7–7.1 s (one after 11 s): 5 s cannot show a real arrival.
        robot: bundled robot name (``--robot``); ``profile`` / ``urdf`` take precedence
            (:func:`~boundary_learn.robot.profile.resolve_profile`).
        profile: the robot's :class:`~boundary_learn.robot.profile.RobotProfile` object (what
            the CLI passes: it travels to the worker processes as itself and is never resolved
            again), a profile file (``--profile``), or None.
        urdf, srdf: URDF (and SRDF) of an arm without a profile (``--urdf``/``--srdf``).
        model_dir: folder searched first for the profile's SCA and JSDF files (``[models]``);
            None (the default): the models bundled with the package.
        sca_model: SCA model file (overrides ``model_dir``'s), or None.
        jsdf_model: JSDF model file (overrides ``model_dir``'s), or None.
        plant: ``"mujoco"`` or ``"pinocchio"``.
        log_every: steps between saved log rows (10 → every 10 ms). The truth is checked every
            step regardless.
        workers: processes running episodes in parallel (capped at the usable CPU count).
        n_spheres: (min, max) number of spheres, inclusive.
        sphere_radius_m: (min, max) sphere radius (m).
        push_force_N: (min, max) magnitude of each push (N).
        n_pushes: (min, max) number of pushes, inclusive.
        push_length_s: (min, max) length of each push (s).
        push_start_s: earliest push start (s).
        push_window_end_s: every push ends by min(this, duration_s − quiet_s) (s).
        quiet_s: the last ``quiet_s`` seconds have no push (s); ``settled`` (simulate()'s:
            ‖q̇‖ < 0.05 rad/s on every step of the last second) is judged inside it.
        damping: λ of the passive law, D = λI (N·s/m); the project's perturbation scenarios use
            20 so that pushes of tens of N move the EE by centimetres.
        max_speed: cap on the DS speed ‖f(x)‖ (m/s).
        ds_gain: K of f(x) = −K(x − x*) (s⁻¹).
        sa_floor: C4 manipulability floor ε_SA (m³); None: the profile's ``[campaign]``
            ``sa_floor`` (0.05 if it has none).
        start_self_margin_m: minimum exact self distance of the start pose (m).
        start_joint_margin_rad: start poses lie this far inside the joint limits (rad).
        start_sphere_margin_m: minimum exact clearance of every body to every sphere at the
            start (m).
        start_mi_margin: start manipulability ≥ sa_floor + this (m³).
        start_in_safe_set: also require the learned SCA barrier Γ(q₀) − margin > 0 at the start
            (the controller's safe set; the truth is still exact geometry).
        min_target_distance_m: ‖x* − x₀‖ at least this (m).
        floor_constraint: the ``floor`` constraint on (every link above the profile's floor and
            off its table box; hard rows). The truth measures the floor either way.
        start_floor_margin_m: the lowest mesh vertex of every link whose lowest point can change
            height at least this far above the floor (links whose lowest point keeps its
            height: above it), and every link's convex pieces this far from the table box, at
            the start (m).
        feasibility_seeds: random IK seeds of :func:`target_feasibility` (besides q₀ and the
            home pose); 0: not checked (``target_feasible`` None).
        variant: how the plant and its sensors differ from the controller's model
            (:class:`~boundary_learn.simulation.variants.PlantVariant`: payload, mass scale,
            friction, q/q̇ noise, control period and jitter); episode i uses it with
            ``noise_seed`` = the episode's seed draw. Nominal by default.
        observer_gain: K_O (s⁻¹) of the momentum observer whose estimate the controller adds to
            τ_ext (:class:`~boundary_learn.control.observer.MomentumObserver`); None: none.
        known_push: the controller is told JᵀF of the push (a wrist force sensor; the observer,
            if any, estimates the rest); False: it is not (the observer alone, as on an arm
            without one).
        draw_plant: each episode draws its own plant from ``variant`` taken as bounds: payload
            uniform in [0, payload_kg], mass scale uniform in [1 − d, 1 + d] with
            d = |mass_scale − 1| (from ``SeedSequence([seed, index, 2])``); noise, friction and
            the control period as given. False: every episode runs ``variant`` itself.
        constraints: registered constraints added to every episode's controller, with config
            overrides (:class:`~boundary_learn.simulation.spec.ConstraintSpec`; ``--constraint
            NAME[:key=value,...]``), e.g. ``ee_floor`` of ``docs/constraints.md``.
        plugins: Python files or modules imported before anything runs, in this process and in
            every worker (``--plugin``): where a user's constraint registers itself. A file's
            sha256 is part of the fingerprint.
    """

    episodes: int
    seed: int = 0
    duration_s: float = 10.0
    robot: str = "panda"
    profile: str | RobotProfile | None = None
    urdf: str | None = None
    srdf: str | None = None
    model_dir: str | None = None
    sca_model: str | None = None
    jsdf_model: str | None = None
    plant: str = "mujoco"
    log_every: int = 10
    workers: int = 1
    n_spheres: tuple[int, int] = (0, 2)
    sphere_radius_m: tuple[float, float] = (0.05, 0.12)
    push_force_N: tuple[float, float] = (5.0, 30.0)
    n_pushes: tuple[int, int] = (1, 3)
    push_length_s: tuple[float, float] = (0.1, 0.4)
    push_start_s: float = 0.2
    push_window_end_s: float = 2.5
    quiet_s: float = 2.5
    damping: float = 20.0
    max_speed: float = 0.5
    ds_gain: float = 50.0
    sa_floor: float | None = None
    start_self_margin_m: float = 0.03
    start_joint_margin_rad: float = 0.15
    start_sphere_margin_m: float = 0.05
    start_mi_margin: float = 0.01
    start_in_safe_set: bool = True
    min_target_distance_m: float = 0.15
    floor_constraint: bool = True
    start_floor_margin_m: float = 0.02
    feasibility_seeds: int = 24
    variant: PlantVariant = dataclasses.field(default_factory=PlantVariant)
    observer_gain: float | None = None
    known_push: bool = True
    draw_plant: bool = False
    constraints: tuple[ConstraintSpec, ...] = ()
    plugins: tuple[str, ...] = ()

    def validate(self) -> None:
        """Raise :class:`ConfigError` for values out of range (and for a constraint no
        plugin registers, or a config field it does not have)."""
        if not isinstance(self.episodes, int) or self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {self.episodes}")
        if not self.duration_s > 0 or not math.isfinite(self.duration_s):
            raise ConfigError(f"--duration must be > 0 s, got {self.duration_s}")
        from boundary_learn.simulation.scenarios import check_duration

        check_duration(self.duration_s)
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {self.seed}")
        shortest = self.push_start_s + self.quiet_s + 0.1
        if self.duration_s < shortest:
            raise ConfigError(f"--duration must be >= {shortest:g} s (pushes from "
                              f"{self.push_start_s:g} s, none in the last {self.quiet_s:g} s), "
                              f"got {self.duration_s:g}")
        if not self.push_window_end_s > self.push_start_s:
            raise ConfigError(f"push_window_end_s must be > push_start_s, got "
                              f"{self.push_window_end_s:g} <= {self.push_start_s:g}")
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.log_every < 1:
            raise ConfigError(f"log_every must be >= 1, got {self.log_every}")
        if not self.start_floor_margin_m >= 0:
            raise ConfigError(f"start_floor_margin_m must be >= 0 m, got "
                              f"{self.start_floor_margin_m}")
        if not isinstance(self.feasibility_seeds, int) or self.feasibility_seeds < 0:
            raise ConfigError(f"feasibility_seeds must be an integer >= 0, got "
                              f"{self.feasibility_seeds}")
        if not isinstance(self.variant, PlantVariant):
            raise ConfigError(f"variant must be a PlantVariant, got {type(self.variant).__name__}")
        self.variant.validate()
        if self.observer_gain is not None and not (math.isfinite(self.observer_gain)
                                                   and self.observer_gain > 0):
            raise ConfigError(f"--observer-gain must be > 0 s⁻¹, got {self.observer_gain}")
        if self.plant not in ("mujoco", "pinocchio"):
            raise ConfigError(f"unknown plant {self.plant!r}; choose mujoco or pinocchio")
        for name in ("n_spheres", "sphere_radius_m", "push_force_N", "n_pushes",
                     "push_length_s"):
            lo, hi = getattr(self, name)
            if lo > hi or lo < 0:
                raise ConfigError(f"{name} must be (min, max) with 0 <= min <= max, got "
                                  f"{(lo, hi)}")
        load_plugins(self.plugins)
        check_constraints(self.constraints)

    def robot_profile(self) -> Any:
        """The robot's :class:`~boundary_learn.robot.profile.RobotProfile` (``profile`` >
        ``urdf`` > ``robot``; a profile object as it is, with the tables of an arm given by its
        URDF alone measured, :func:`_with_arm_tables`)."""
        if self.profile is not None and not isinstance(self.profile, str | Path):
            return _with_arm_tables(self.profile)
        return _profile(self.robot, self.profile, self.urdf, self.srdf)

    def floor(self) -> float:
        """C4's MI floor ε_SA (m³): ``sa_floor``, else the profile's."""
        if self.sa_floor is not None:
            return float(self.sa_floor)
        return float(self.robot_profile().campaign_value("sa_floor", 0.05))

    def arm_value(self, key: str) -> Any:
        """``key`` (one of :data:`ARM_KEYS`: the start clearances, the MI margin, the sphere
        radii) as this arm uses it: the profile's ``[campaign]`` entry when it has one
        (``robot init`` measures them on the arm), else this config's field."""
        if key not in ARM_KEYS:
            raise KeyError(key)
        v = self.robot_profile().campaign_value(key, None)
        if v is None:
            return getattr(self, key)
        return tuple(float(x) for x in v) if isinstance(v, list | tuple) else float(v)

    def model_paths(self) -> dict[str, Path]:
        """{"sca": path, "jsdf": path} of the model files the episodes use."""
        prof = self.robot_profile()
        d = self.model_dir
        return {"sca": Path(self.sca_model) if self.sca_model else prof.find_model("sca", d),
                "jsdf": Path(self.jsdf_model) if self.jsdf_model else prof.find_model("jsdf", d)}

    def to_dict(self) -> dict[str, Any]:
        """The fields, with :data:`ARM_KEYS` as the arm uses them (:meth:`arm_value`)."""
        d = {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
             for f in dataclasses.fields(self)}
        if self.profile is not None and not isinstance(self.profile, str | Path):
            d.update(profile_fields(self.profile))  # recorded as the options that name it
        d["variant"] = self.variant.to_dict()
        d["constraints"] = [c.to_dict() for c in self.constraints]
        try:
            for k in ARM_KEYS:
                v = self.arm_value(k)
                d[k] = list(v) if isinstance(v, tuple) else v
        except BoundaryLearnError:  # an unreadable profile is reported where it is used
            pass
        return d

    def fingerprint(self, model_sha256: dict[str, str]) -> dict[str, Any]:
        """What must match for two runs to share an output folder: every field but
        ``episodes``, ``workers`` and the model paths (their contents count, by sha256), and
        the package's source code (a changed controller must not be mixed into old episodes)."""
        d = self.to_dict()
        for k in ("episodes", "workers", "model_dir", "sca_model", "jsdf_model", "profile",
                  "urdf", "srdf"):
            d.pop(k)
        prof = self.robot_profile()
        d["robot"] = prof.name
        d["profile_sha256"] = prof.sha256()
        d["sa_floor"] = self.floor()
        from boundary_learn._version import __version__

        d["model_sha256"] = dict(model_sha256)
        d["plugins"] = plugin_fingerprint(self.plugins)
        d["boundary_learn_version"] = __version__
        d["code_sha256"] = code_sha256()
        return d


@dataclass(frozen=True)
class Episode:
    """One drawn episode.

    Attributes:
        index: episode index in the campaign.
        seed: the campaign seed (the episode draws from ``SeedSequence([seed, index])``).
        kind: target kind (one of :data:`TARGET_KINDS`).
        scenario: what :func:`~boundary_learn.simulation.runner.simulate` runs.
        start_self_distance_m: exact self distance of q₀ (m).
        start_min_sphere_clearance_m: exact clearance of q₀ to the spheres (m; None: none).
        start_manipulability: MI(q₀) (m³).
        start_draws: start poses drawn until one was accepted.
    """

    index: int
    seed: int
    kind: str
    scenario: Scenario
    start_self_distance_m: float
    start_min_sphere_clearance_m: float | None
    start_manipulability: float
    start_draws: int

    def describe(self) -> dict[str, Any]:
        s = self.scenario
        return {
            "index": self.index, "seed": self.seed, "kind": self.kind,
            "q0_rad": list(s.q0), "x_star_m": list(s.x_star),
            "spheres": [{"centre_m": list(c), "radius_m": r} for c, r in s.obstacles],
            "pushes": [{"start_s": p.start, "end_s": p.end, "force_N": list(p.force)}
                       for p in s.forces.pulses],
            "start_self_distance_m": self.start_self_distance_m,
            "start_min_sphere_clearance_m": self.start_min_sphere_clearance_m,
            "start_manipulability": self.start_manipulability,
            "start_draws": self.start_draws,
        }


# --------------------------------------------------------------------------- per-process tools
@functools.lru_cache(maxsize=8)
def _profile(robot: str, profile: str | None, urdf: str | None, srdf: str | None) -> Any:
    """The campaign's robot profile from option strings (:meth:`CampaignConfig.robot_profile`;
    an arm given by ``--urdf`` alone gets its tables measured, :func:`_with_arm_tables`)."""
    from boundary_learn.robot.profile import resolve_profile

    prof = resolve_profile(robot, profile=profile, urdf=urdf, srdf=srdf)
    if profile is None and urdf is not None:
        prof = _with_arm_tables(prof)
    return prof


_ARM_TABLES: dict[str, Any] = {}


def _with_arm_tables(prof: Any) -> Any:
    """``prof``, or — for an arm given by its URDF alone (no profile file, no ``[campaign]``
    table) — ``prof`` with its ``[campaign]`` and ``[workspace]`` tables measured on the arm.
    Without them the defaults are the Panda's (C4's MI floor 0.05 m³, the floor at z = 0),
    which another arm may never meet (the TALOS left arm: best MI 0.048 m³, home below
    z = 0), so they are measured here as ``robot init`` does
    (:func:`~boundary_learn.intake.arm_tables.campaign_table`,
    :func:`~boundary_learn.intake.arm_tables.workspace_table`; seeded, so every process gets the
    same tables), once per process and profile."""
    if prof.source is not None or prof.campaign:
        return prof
    key = prof.sha256()
    if key not in _ARM_TABLES:
        from boundary_learn.intake.arm_tables import campaign_table, workspace_table

        arm = prof.robot()
        home = prof.home_q(arm)
        camp, _ = campaign_table(arm, home)
        work = dict(prof.workspace) or workspace_table(arm, home)[0]
        _ARM_TABLES[key] = dataclasses.replace(prof, campaign=camp, workspace=work)
    return _ARM_TABLES[key]


def profile_fields(profile: Any) -> dict[str, Any]:
    """The robot options that name ``profile`` (a
    :class:`~boundary_learn.robot.profile.RobotProfile`), as :class:`CampaignConfig` records
    them in ``campaign.json``: ``robot`` (bundled), ``profile`` (its file) or ``urdf``, and
    ``srdf`` where it is not the profile's own."""
    from boundary_learn.robot.profile import BUNDLED_DIR, RobotProfile

    if not isinstance(profile, RobotProfile):
        raise TypeError(f"profile must be a RobotProfile, got {type(profile).__name__}")
    if profile.source is not None and profile.source.parent == BUNDLED_DIR:
        return {"robot": profile.name, "profile": None, "urdf": None,
                "srdf": None if profile.srdf == RobotProfile.bundled(profile.name).srdf
                else str(profile.srdf_path)}
    if profile.source is not None:
        return {"robot": profile.name, "profile": str(profile.source), "urdf": None,
                "srdf": None if profile.srdf == RobotProfile.load(profile.source).srdf
                else str(profile.srdf_path)}
    return {"robot": profile.name, "profile": None, "urdf": str(profile.urdf_path),
            "srdf": str(profile.srdf_path) if profile.srdf_path else None}


@functools.lru_cache(maxsize=1)
def code_sha256() -> str:
    """sha256 over the ``boundary_learn`` package's ``.py`` files (relative path + bytes), as
    they were when first asked in this process."""
    import boundary_learn

    root = Path(boundary_learn.__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()

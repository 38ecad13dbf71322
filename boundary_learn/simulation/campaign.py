"""Randomized safety campaign: many seeded episodes with every constraint on, checked against
exact geometry and the real arm's limits.

Each episode is a :class:`~boundary_learn.simulation.scenarios.Scenario` drawn from
``np.random.SeedSequence([campaign seed, episode index])`` alone, so any episode can be rerun
(:func:`make_episode`, :func:`run_episode`) without the rest of the campaign:

* **start** q₀: uniform inside the joint limits shrunk by ``start_joint_margin_rad``, kept when
  the exact self distance (GJK/EPA on the convex collision meshes) exceeds
  ``start_self_margin_m``, the manipulability exceeds the C4 floor by ``start_mi_margin`` and —
  with ``start_in_safe_set`` — the learned SCA's barrier is positive (an ECBF only promises
  invariance of its safe set from a state inside it);
* **target** x* of one of :data:`TARGET_KINDS`: ``inside_body`` (a point in the robot's base
  column: unreachable, the arm must hold at the self-collision boundary), ``behind_sphere``
  (beyond a sphere placed between the EE and the target) or ``workspace`` (anywhere reachable);
  the robot's geometry comes from its profile's ``[campaign]`` table (:class:`CampaignGeometry`);
* **spheres**: 0–2 (``behind_sphere``: at least one) of radius 5–12 cm, centred near the EE's
  straight path to x* so that they are in the way, each kept only if every body of the start
  pose is ``start_sphere_margin_m`` clear of it (exact mesh SDF);
* **pushes**: 1–3 world-frame forces of 5–30 N on the EE in random directions, all over by
  ``push_window_end_s`` (2.5 s) and before the last ``quiet_s`` seconds (so that "settled" can
  be judged); where pushes overlap, their sum is capped at the largest magnitude (the force on
  the EE never exceeds ``push_force_N[1]``).

Start poses also keep every link that can move down ``start_floor_margin_m`` above the profile's
floor (``[workspace] floor_z``) and off its table box (exact geometry), whether or not the
``floor`` constraint is on (``floor_constraint``, default on), so a campaign with and without
it draws the same episodes. Before an episode runs, :func:`target_feasibility` searches for a
configuration at its target that the controller could rest in (damped-least-squares IK from
seeded starts, each solution checked with exact geometry, the SCA model's safe set and the C4
floor): ``inside_body`` targets have none, ``behind_sphere`` targets often none; the
episode's ``target`` metrics and ``flags["target_feasible"]`` record the answer, and
``settled`` is split into ``reached_target`` and ``constrained_equilibrium`` (settled short
of x*, held by a constraint).

Every episode runs :func:`~boundary_learn.simulation.runner.simulate` (MuJoCo plant, the
R-CBF-QP at 1 kHz) with C1–C4 on. Its truth comes from exact geometry and per-step checks of the
real arm's limits (:class:`~boundary_learn.robot.limits.ArmLimits`) — the metrics that
``simulate()`` computes at every 1-ms step. An episode is one
:class:`~boundary_learn.simulation.spec.RunSpec` (the drawn scenario, the campaign's profile
object, the model files by path, the episode's plant variant, and ``constraints``: any
registered constraint added by name, a user's too — its module is imported in every worker
from ``plugins``).

Output folder::

    DIR/campaign.json              config, fingerprint, per-episode summary, aggregates
    DIR/models/                    copies of the model files the episodes used (sha256 in config)
    DIR/episode-NNNN/metrics.json  simulate()'s metrics + the episode's draw + violation flags
    DIR/episode-NNNN/log.npz       t, q, dq, x, tau, f_ext, self_distance, obstacle_clearance, …

An episode is finished when its ``metrics.json`` exists (written last, atomically, after an
atomic ``log.npz``); rerunning the same campaign skips finished episodes. Before anything in the
folder is written, :func:`check_campaign_folder` validates it: every episode's ``metrics.json``
(parses, complete, this episode's) and ``log.npz`` (opens, every member's CRC, its arrays) —
damaged episodes are named in one warning and re-run, finished ones kept — and
``campaign.json``: another configuration's is refused (:class:`CampaignMismatchError`) unless
``force=True``, which deletes the old run's files; a damaged or missing one is rebuilt from the
episodes (each records its campaign's fingerprint, ``campaign_fingerprint``) or, when they do
not record it, refused with what to do. ``campaign.json`` is rewritten only when the run is
complete, so a run that fails leaves it as it was.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.errors import BoundaryLearnError, ConfigError
from boundary_learn.robot.assets import sha256_file
from boundary_learn.simulation.models import ModelNotFoundError
from boundary_learn.simulation.scenarios import (
    PAPER_CONSTRAINTS,
    ForcePulse,
    ForceSchedule,
    Scenario,
)
from boundary_learn.simulation.spec import (
    ConstraintSpec,
    RunSpec,
    check_constraints,
    load_plugins,
    plugin_fingerprint,
)
from boundary_learn.simulation.variants import PlantVariant

if TYPE_CHECKING:
    from boundary_learn.robot.profile import RobotProfile

__all__ = [
    "AGGREGATE_KEYS",
    "TARGET_KINDS",
    "CampaignConfig",
    "CampaignFolder",
    "CampaignGeometry",
    "CampaignMismatchError",
    "Episode",
    "aggregate",
    "check_campaign_folder",
    "episode_dir",
    "episode_models",
    "episode_spec",
    "episode_variant",
    "make_episode",
    "prepare_campaign",
    "read_episode",
    "run_campaign",
    "run_episode",
    "target_feasibility",
]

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


@dataclass(frozen=True)
class CampaignGeometry:
    """Where a campaign on one arm draws its targets (m, base frame), from the profile's
    ``[campaign]`` table.

    Attributes:
        shoulder: (3,) centre of the workspace shell: the origin of the link the second joint
            moves, at the home pose (Panda: panda_link2 at z = 0.333 m).
        reach_m: the arm's reach from the shoulder (``reach_m``; default: the largest
            shoulder–EE distance over 2 000 seeded uniform configurations).
        target_distance_m: (min, max) shoulder distance of ``workspace`` targets, (0.3/0.85,
            0.75/0.85)·reach (Panda: 0.3–0.75 m).
        min_target_z_m: lowest target height (``min_target_z_m``, default 0.1 m).
        base_column_radius_m: half-width of the square of ``inside_body`` targets around the
            base axis (``base_column_radius_m``, default 0.1 m).
        base_column_top_m: top of the ``inside_body`` targets (``base_column_top_m``; default
            shoulder height + 0.25·reach).
    """

    shoulder: tuple[float, float, float]
    reach_m: float
    target_distance_m: tuple[float, float]
    min_target_z_m: float
    base_column_radius_m: float
    base_column_top_m: float

    @classmethod
    def of(cls, profile: Any, robot: Any) -> CampaignGeometry:
        """The geometry of ``profile``'s arm (``robot`` is its RobotModel)."""
        tree = robot.tree
        link = tree.link_names[int(np.flatnonzero(np.asarray(tree.q_index) ==
                                                  min(1, robot.n_joints - 1))[0])]
        home = profile.home_q(robot)
        sh = np.asarray(robot.fk(home, [link])[0][:3, 3], dtype=float)
        reach = profile.campaign_value("reach_m", None)
        if reach is None:
            q = robot.sample_uniform(np.random.default_rng(0), 2000)
            ee = robot.fk(q, [robot.end_effector])[:, 0, :3, 3]
            reach = float(np.linalg.norm(ee - sh, axis=1).max())
        reach = float(reach)
        top = profile.campaign_value("base_column_top_m", float(sh[2]) + 0.25 * reach)
        return cls((float(sh[0]), float(sh[1]), float(sh[2])), reach,
                   (reach * (0.3 / 0.85), reach * (0.75 / 0.85)),
                   float(profile.campaign_value("min_target_z_m", 0.1)),
                   float(profile.campaign_value("base_column_radius_m", 0.1)), float(top))


@dataclass
class _Tools:
    robot: Any
    profile: Any
    geometry: CampaignGeometry
    gt: Any
    dyn: Any
    limits: Any
    sca: Any = None


_TOOLS: dict[tuple[str, str], _Tools] = {}


def _tools(config: CampaignConfig, sca_model: Path | None) -> _Tools:
    """Robot, profile, exact geometry, dynamics and the SCA model file ``sca_model`` (None:
    none), built once per process."""
    prof = config.robot_profile()
    key = (prof.sha256(), str(sca_model))
    if key not in _TOOLS:
        from boundary_learn.control import PinocchioDynamics
        from boundary_learn.simulation.ground_truth import GroundTruth

        robot = prof.robot()
        sca = None
        if sca_model is not None:
            from boundary_learn.simulation.models import load_models

            sca, _ = load_models(None, robot, sca=True, jsdf=False, profile=prof,
                                 sca_model=sca_model)
        _TOOLS[key] = _Tools(robot, prof, CampaignGeometry.of(prof, robot), GroundTruth(robot),
                             PinocchioDynamics.from_robot(robot), prof.arm_limits(robot), sca)
    return _TOOLS[key]


def episode_models(config: CampaignConfig, model_dir: str | Path | None = None
                   ) -> dict[str, Path]:
    """{"sca": path, "jsdf": path} an episode runs: the profile's file names in ``model_dir``
    (:func:`run_campaign` passes its ``out/models`` copies), or the config's files
    (:meth:`CampaignConfig.model_paths`) when None."""
    if model_dir is None:
        return config.model_paths()
    prof = config.robot_profile()
    return {k: Path(model_dir) / prof.model_file(k) for k in ("sca", "jsdf")}


def _episode_tools(config: CampaignConfig, models: dict[str, Path]) -> _Tools:
    return _tools(config, models["sca"] if config.start_in_safe_set else None)


# --------------------------------------------------------------------------- drawing episodes
def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return np.asarray(v / np.linalg.norm(v))


def _workspace_point(rng: np.random.Generator, geo: CampaignGeometry) -> np.ndarray:
    """A point the arm can reach: ``geo.target_distance_m`` from the shoulder, z ≥
    ``geo.min_target_z_m`` (Panda: 0.3–0.75 m from z = 0.333 m, z ≥ 0.1 m)."""
    shoulder = np.asarray(geo.shoulder, dtype=float)
    while True:
        p = shoulder + _unit(rng) * rng.uniform(*geo.target_distance_m)
        if p[2] >= geo.min_target_z_m:
            return p


#: Start poses drawn before a campaign gives up (one line naming the requirement that failed).
_START_DRAWS = 20_000


def _sample_start(cfg: CampaignConfig, tools: _Tools, rng: np.random.Generator
                  ) -> tuple[np.ndarray, float, float, int]:
    from boundary_learn.control import manipulability

    lo = np.asarray(tools.robot.lower, dtype=float) + cfg.start_joint_margin_rad
    hi = np.asarray(tools.robot.upper, dtype=float) - cfg.start_joint_margin_rad
    eps_sca = max(float(getattr(tools.sca, "margin", 0.0)), 0.0) if tools.sca else 0.0
    if np.any(lo >= hi):
        bad = [n for n, a, b in zip(tools.robot.joint_names, lo, hi, strict=True) if a >= b]
        raise ConfigError(f"campaign: no start pose can lie {cfg.start_joint_margin_rad:g} rad "
                          f"inside the limits of {', '.join(bad)} (range too small); lower "
                          "start_joint_margin_rad")
    need_mi = cfg.floor() + float(cfg.arm_value("start_mi_margin"))
    need_sd = float(cfg.arm_value("start_self_margin_m"))
    floor_z, box = tools.profile.floor_z(), tools.profile.table_box()
    failed = {"mi": 0, "self": 0, "sca": 0, "floor": 0}
    best_mi = 0.0
    for draws in range(1, _START_DRAWS + 1):
        q = rng.uniform(lo, hi)
        mi = manipulability(tools.dyn.frame_jacobian(q)[:3])
        best_mi = max(best_mi, float(mi))
        if mi < need_mi:
            failed["mi"] += 1
            continue
        fc = tools.gt.floor_clearance(q, floor_z)[0]
        moves = tools.gt.floor_height_varies
        # links whose lowest point keeps its height (a first link turning about the vertical)
        # cannot approach the floor: they need only be above it
        if float(fc[moves].min(initial=np.inf)) < cfg.start_floor_margin_m \
                or float(fc[~moves].min(initial=np.inf)) < 0.0 or (box is not None and float(
                    tools.gt.table_clearance(q, box).min(initial=np.inf))
                < cfg.start_floor_margin_m):
            failed["floor"] += 1
            continue
        sd = float(tools.gt.self_distance(q)[0])
        if sd <= need_sd:
            failed["self"] += 1
            continue
        if cfg.start_in_safe_set and tools.sca is not None:
            if float(np.asarray(tools.sca.value(q)).reshape(-1)[0]) - eps_sca <= 0:
                failed["sca"] += 1
                continue
        return q, sd, mi, draws
    n = _START_DRAWS
    if failed["mi"] == n:
        why = (f"the manipulability floor: MI ≥ sa_floor {cfg.floor():.3g} + start_mi_margin "
               f"{need_mi - cfg.floor():.3g} m³ was reached by none (best {best_mi:.3g} m³); "
               "lower sa_floor / start_mi_margin in the profile's [campaign] table (`robot "
               "init` measures them on the arm)")
    elif failed["floor"] >= n - failed["mi"]:
        why = (f"the floor: every pose above the MI floor has a link within "
               f"start_floor_margin_m {cfg.start_floor_margin_m:g} m of the floor (floor_z "
               f"{floor_z:g} m) or the table; check the profile's [workspace] table")
    elif failed["self"] >= failed["sca"]:
        why = (f"the start self distance: {failed['self']} of the {n - failed['mi']} poses above "
               f"the MI floor are closer than start_self_margin_m {need_sd:g} m to "
               "self-collision; lower it in the profile's [campaign] table")
    else:
        why = (f"the SCA model's safe set: {failed['sca']} poses that pass the other tests have "
               f"Γ(q) − margin {eps_sca:g} ≤ 0 (the model refuses them); use a better-trained "
               "or certified SCA model")
    raise ConfigError(f"campaign: no admissible start pose for {tools.robot.name} in {n} "
                      f"draws: {why}")


def _sphere_ok(c: np.ndarray, r: float, q0: np.ndarray, cfg: CampaignConfig,
               tools: _Tools) -> float | None:
    """Exact min clearance of the start pose to sphere (c, r), or None if below the margin."""
    clr = float(tools.gt.obstacle_clearance(q0, [(c, r)]).min())
    return clr if clr > float(cfg.arm_value("start_sphere_margin_m")) else None


#: Target draws per start pose, and start poses tried, before an episode gives up.
_TARGET_DRAWS = 200
_TARGET_STARTS = 20


def _draw_target(cfg: CampaignConfig, tools: _Tools, rng: np.random.Generator, kind: str,
                 q0: np.ndarray, x0: np.ndarray
                 ) -> tuple[np.ndarray, list[tuple[np.ndarray, float]], list[float]] | None:
    """(x*, spheres, their start clearances) of a ``kind`` target at least
    ``min_target_distance_m`` from the start EE position ``x0`` (``behind_sphere``: with the
    sphere in the way, clear of the start pose), or None after :data:`_TARGET_DRAWS` draws."""
    geo = tools.geometry
    for _ in range(_TARGET_DRAWS):
        spheres: list[tuple[np.ndarray, float]] = []
        clearances: list[float] = []
        if kind == "inside_body":
            b = geo.base_column_radius_m
            x_star = np.array([rng.uniform(-b, b), rng.uniform(-b, b),
                               rng.uniform(geo.min_target_z_m, geo.base_column_top_m)])
        elif kind == "workspace":
            x_star = _workspace_point(rng, geo)
        else:
            r = float(rng.uniform(*cfg.arm_value("sphere_radius_m")))
            d = _workspace_point(rng, geo) - x0
            d /= max(float(np.linalg.norm(d)), 1e-9)
            c = x0 + d * (r + rng.uniform(0.08, 0.25))
            clr = _sphere_ok(c, r, q0, cfg, tools)
            if clr is None:
                continue
            x_star = c + d * (r + rng.uniform(0.05, 0.2))
            spheres.append((c, r))
            clearances.append(clr)
        if float(np.linalg.norm(x_star - x0)) >= cfg.min_target_distance_m:
            return x_star, spheres, clearances
    return None


def make_episode(config: CampaignConfig, index: int, *, model_dir: str | Path | None = None
                 ) -> Episode:
    """Draw episode ``index`` of the campaign (deterministic in (config, model files, index)).

    ``model_dir``: folder with the models under the profile's file names (default: the
    config's files, :func:`episode_models`); only the SCA model is used here (start poses
    inside its safe set).
    """
    config.validate()
    return _draw(config, index, _episode_tools(config, episode_models(config, model_dir)))


def _draw(cfg: CampaignConfig, index: int, tools: _Tools) -> Episode:
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, index]))
    kind = TARGET_KINDS[int(rng.integers(len(TARGET_KINDS)))]
    draws = 0
    for _ in range(_TARGET_STARTS):  # a start that admits no target of this kind: a new start
        q0, sd0, mi0, n = _sample_start(cfg, tools, rng)
        draws += n
        x0 = np.asarray(tools.dyn.frame_position(q0), dtype=float)
        n_sph = int(rng.integers(cfg.n_spheres[0], cfg.n_spheres[1] + 1))
        if kind == "behind_sphere":
            n_sph = max(n_sph, 1)
        found = _draw_target(cfg, tools, rng, kind, q0, x0)
        if found is not None:
            break
    else:
        raise ConfigError(f"episode {index}: no {kind} target ({_TARGET_DRAWS} draws) from any "
                          f"of {_TARGET_STARTS} start poses: this arm's [campaign] geometry "
                          "(target_distance_m, min_target_z_m, base column, sphere radii) "
                          "leaves no room for one; widen it in the profile")
    assert found is not None
    x_star, spheres, clearances = found
    for _ in range(200):  # the remaining spheres, near the straight path x0 → x*
        if len(spheres) >= n_sph:
            break
        r = float(rng.uniform(*cfg.arm_value("sphere_radius_m")))
        c = x0 + rng.uniform(0.3, 0.8) * (x_star - x0) + rng.normal(scale=0.05, size=3)
        clr = _sphere_ok(c, r, q0, cfg, tools)
        if clr is not None:
            spheres.append((c, r))
            clearances.append(clr)
    # pushes: all over before the quiet tail
    push_end = min(cfg.push_window_end_s, cfg.duration_s - cfg.quiet_s)
    pulses: list[ForcePulse] = []
    for _ in range(int(rng.integers(cfg.n_pushes[0], cfg.n_pushes[1] + 1))):
        start = float(rng.uniform(min(cfg.push_start_s, push_end), push_end))
        end = min(start + float(rng.uniform(*cfg.push_length_s)), push_end)
        f = _unit(rng) * rng.uniform(*cfg.push_force_N)
        if end > start:
            pulses.append(ForcePulse(start, end, (float(f[0]), float(f[1]), float(f[2]))))
    pulses.sort(key=lambda p: p.start)
    sc = Scenario(
        name=f"campaign-{index:04d}",
        description=f"campaign seed {cfg.seed} episode {index}: target {kind}, "
                    f"{len(spheres)} sphere(s), {len(pulses)} push(es)",
        duration_s=float(cfg.duration_s),
        x_star=(float(x_star[0]), float(x_star[1]), float(x_star[2])),
        ds_gain=cfg.ds_gain,
        max_speed=cfg.max_speed,
        damping=cfg.damping,
        obstacles=tuple(((float(c[0]), float(c[1]), float(c[2])), float(r))
                        for c, r in spheres),
        forces=ForceSchedule(tuple(pulses), max_norm=float(cfg.push_force_N[1])),
        constraints=frozenset(PAPER_CONSTRAINTS) | ({"floor"} if cfg.floor_constraint else set()),
        q0=tuple(float(v) for v in q0),
        sa_floor=cfg.floor(),
        quick_duration_s=float(cfg.duration_s),
        robot=tools.profile.name,
    )
    return Episode(index, cfg.seed, kind, sc, sd0,
                   float(min(clearances)) if clearances else None, float(mi0), draws)


# --------------------------------------------------------------------------- target feasibility
#: IK iterations per seed, and how close (m) a solution must come to x* to count.
_IK_ITERATIONS = 100
_IK_TOLERANCE_M = 0.005


def target_feasibility(cfg: CampaignConfig, tools: _Tools, ep: Episode) -> dict[str, Any]:
    """Does episode ``ep``'s target have a configuration the controller could rest in?

    Damped-least-squares IK for x* from q₀, the home pose and ``cfg.feasibility_seeds`` seeded
    uniform configurations (the episode's own stream, ``SeedSequence([seed, index, 1])``),
    ``_IK_ITERATIONS`` steps each, kept C1's ε inside the joint limits. A solution within
    ``_IK_TOLERANCE_M`` of x* is *admissible* when its exact self distance is > 0, the SCA
    model's barrier Γ(q) − margin ≥ 0 (when the campaign loaded it), its manipulability ≥ C4's
    floor, every link is ≥ C3's ε (ControllerConfig.eps_eca) clear of every sphere and (with
    the floor on) ≥ the floor constraint's margin above the floor (exact geometry).

    Returns ``{"feasible": True | False | None, "method", "seeds", "solutions", "admissible",
    "rejected": {reason: count}}``: True when an admissible solution was found; False when none
    was (no proof: a sampling search — but an ``inside_body`` target is infeasible by
    construction); None when not checked (``feasibility_seeds`` = 0).
    """
    from boundary_learn.control import ControllerConfig, FloorConfig, manipulability

    if cfg.feasibility_seeds == 0:
        return {"feasible": None, "method": "not checked (feasibility_seeds = 0)"}
    robot, dyn, gt, sc = tools.robot, tools.dyn, tools.gt, ep.scenario
    cc = ControllerConfig()
    lo = np.asarray(robot.lower, dtype=float) + cc.eps_jl
    hi = np.asarray(robot.upper, dtype=float) - cc.eps_jl
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, ep.index, 1]))
    seeds = [np.asarray(sc.q0, dtype=float), tools.profile.home_q(robot),
             *rng.uniform(lo, hi, size=(cfg.feasibility_seeds, robot.n_joints))]
    x_star = np.asarray(sc.x_star, dtype=float)
    eps_sca = max(float(getattr(tools.sca, "margin", 0.0)), 0.0) if tools.sca else 0.0
    floor_need = FloorConfig().margin if cfg.floor_constraint else 0.0
    rejected = {"unreached": 0, "mi": 0, "floor": 0, "self": 0, "sca": 0, "sphere": 0}
    solutions = 0
    for q in seeds:
        q = np.clip(q, lo, hi)
        for _ in range(_IK_ITERATIONS):
            e = x_star - dyn.frame_position(q)
            if float(np.linalg.norm(e)) < 1e-4:
                break
            J = dyn.frame_jacobian(q)[:3]
            q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), e), lo, hi)
        if float(np.linalg.norm(x_star - dyn.frame_position(q))) > _IK_TOLERANCE_M:
            rejected["unreached"] += 1
            continue
        solutions += 1
        box = tools.profile.table_box()
        if manipulability(dyn.frame_jacobian(q)[:3]) < sc.sa_floor:
            rejected["mi"] += 1
        elif float(gt.floor_clearance(q, tools.profile.floor_z()).min(initial=np.inf)) \
                < floor_need or (box is not None and cfg.floor_constraint and float(
                    gt.table_clearance(q, box).min(initial=np.inf)) < floor_need):
            rejected["floor"] += 1
        elif float(gt.self_distance(q)[0]) <= 0:
            rejected["self"] += 1
        elif tools.sca is not None and float(
                np.asarray(tools.sca.value(q)).reshape(-1)[0]) - eps_sca < 0:
            rejected["sca"] += 1
        elif sc.obstacles and float(gt.obstacle_clearance(q, sc.obstacles).min()) < cc.eps_eca:
            rejected["sphere"] += 1
        else:
            return {"feasible": True, "method": _FEASIBILITY_METHOD, "seeds": len(seeds),
                    "solutions": solutions, "admissible": 1, "rejected": rejected,
                    "q_rad": q.tolist()}
    return {"feasible": False, "method": _FEASIBILITY_METHOD, "seeds": len(seeds),
            "solutions": solutions, "admissible": 0, "rejected": rejected}


_FEASIBILITY_METHOD = ("damped-least-squares IK from q0, home and seeded uniform starts; "
                       "exact self distance, SCA safe set, MI floor, sphere clearance ≥ ε_ECA, "
                       "floor margin")


def _flags(m: dict[str, Any]) -> dict[str, bool | None]:
    """Per-episode violation flags from the metrics (one source: simulate()'s keys);
    ``hard_violation``: any hard row family exceeded
    (:func:`~boundary_learn.simulation.runner.hard_violation_steps`); ``target_feasible`` is
    None when not checked."""
    from boundary_learn.simulation.runner import hard_violation_steps

    rk = m.get("reflex_steps_by_kind") or {}
    clr = m.get("true_min_obstacle_clearance_m")
    return {
        "true_self_collision": int(m["true_self_collision_steps"]) > 0,
        "sphere_penetration": int(m.get("true_sphere_penetration_steps") or 0) > 0
        or (clr is not None and clr < 0),
        "joint_limit_violation": int(rk.get("position", 0)) > 0
        or int(m.get("joint_limit_violations") or 0) > 0,
        "velocity_limit_violation": float(m["max_joint_speed_ratio"]) > 1.0,
        "acceleration_limit_violation": float(m["max_joint_acceleration_ratio"]) > 1.0,
        "torque_limit_violation": float(m["max_torque_ratio"]) > 1.0 + 1e-9,
        "torque_rate_violation": float(m["max_torque_rate_ratio"]) > 1.0 + 1e-9,
        "reflex": int(m["reflex_steps"]) > 0,
        "settled": bool(m["settled"]),
        "fallback": int(m["qp_fallback_steps"]) > 0,
        # added with the floor constraint and the honest claims (issue 20)
        "floor_penetration": int(m.get("true_floor_penetration_steps") or 0) > 0
        or (m.get("true_min_floor_clearance_m") is not None
            and float(m["true_min_floor_clearance_m"]) < 0),
        "hard_violation": any(bool(v) for v in hard_violation_steps(m).values()),
        "reached_target": bool(m.get("reached_target")),
        "constrained_equilibrium": bool(m.get("constrained_equilibrium")),
        "target_feasible": (m.get("target") or {}).get("feasible"),
    }


#: Per-episode numbers copied into campaign.json's episode list (and used by the report).
SUMMARY_KEYS = (
    "steps", "true_min_self_distance_m", "true_self_collision_steps",
    "true_min_obstacle_clearance_m", "true_sphere_penetration_steps",
    "min_joint_limit_margin_rad", "max_joint_speed_ratio", "max_joint_acceleration_ratio",
    "max_torque_ratio", "max_torque_rate_Nm_s", "max_torque_rate_ratio", "reflex_steps",
    "reflex_steps_by_kind", "settled", "qp_fallback_steps", "fallback_steps_by_level",
    "final_position_error_m", "min_manipulability",
    "true_min_floor_clearance_m", "true_floor_penetration_steps", "hard_violation_steps",
    "reached_target", "constrained_equilibrium", "settle_time_s", "reach_time_s",
    "control_steps", "qp_positive_work_J", "fallback_positive_work_J", "fallback_net_work_J",
    "non_dissipative_fallback_commands",
)


def episode_dir(out: str | Path, index: int) -> Path:
    """``out/episode-NNNN``."""
    return Path(out) / f"episode-{index:04d}"


def run_episode(config: CampaignConfig, index: int, out: str | Path | None = None,
                *, model_dir: str | Path | None = None,
                fingerprint: dict[str, Any] | None = None) -> dict[str, Any]:
    """Draw and simulate episode ``index``; return its metrics (and write
    ``out/episode-NNNN/{log.npz, metrics.json}`` when ``out`` is given).

    Args:
        config: the campaign.
        index: episode index (≥ 0).
        out: campaign folder, or None to write nothing.
        model_dir: folder holding the models under the profile's file names (default: the
            config's files; :func:`run_campaign` passes its ``out/models`` copies).
        fingerprint: the campaign's :meth:`CampaignConfig.fingerprint`, recorded in the
            episode's metrics (``campaign_fingerprint``): a campaign folder whose
            ``campaign.json`` is damaged is rebuilt from its episodes with it.
    """
    from boundary_learn.simulation.output import _jsonable
    from boundary_learn.simulation.runner import simulate

    t0 = time.perf_counter()
    config.validate()
    models = episode_models(config, model_dir)
    tools = _episode_tools(config, models)
    ep = _draw(config, index, tools)
    res = simulate(episode_spec(config, index, ep, tools, models))
    metrics = dict(res.metrics)
    log = res.log
    metrics["truth_source"] = "simulate() per-step metrics"
    metrics["episode"] = ep.describe()
    metrics["target"] = target_feasibility(config, tools, ep)
    metrics["flags"] = _flags(metrics)
    metrics["arm_limits"] = tools.limits.to_dict()
    metrics["wall_s"] = time.perf_counter() - t0
    if fingerprint is not None:
        metrics["campaign_fingerprint"] = fingerprint
    metrics = _jsonable(metrics)
    if out is not None:
        d = episode_dir(out, index)
        d.mkdir(parents=True, exist_ok=True)
        tmp_log = d / f".log.{os.getpid()}.tmp.npz"
        np.savez_compressed(tmp_log, **log)  # type: ignore[arg-type]
        os.replace(tmp_log, d / "log.npz")  # atomic: a crash never leaves half a log
        tmp = d / ".metrics.json.tmp"
        tmp.write_text(json.dumps(metrics, indent=2) + "\n")
        os.replace(tmp, d / "metrics.json")  # written last: marks the episode finished
    return metrics


def episode_spec(config: CampaignConfig, index: int, ep: Episode, tools: _Tools,
                 models: dict[str, Path]) -> RunSpec:
    """The :class:`~boundary_learn.simulation.spec.RunSpec` of episode ``index``: its drawn
    scenario on the campaign's profile and robot objects, the model files by path, its plant
    variant (:func:`episode_variant`) and the campaign's added constraints."""
    return RunSpec(ep.scenario, profile=tools.profile, robot=tools.robot, model_dir=None,
                   sca_model=models["sca"], jsdf_model=models["jsdf"], plant=config.plant,
                   variant=episode_variant(config, index), constraints=config.constraints,
                   observer_gain=config.observer_gain,
                   external_torque_estimate=config.known_push, ground_truth=tools.gt,
                   log_every=config.log_every)


def episode_variant(config: CampaignConfig, index: int) -> PlantVariant:
    """Episode ``index``'s plant variant: the config's (or, with ``draw_plant``, one drawn
    within its bounds from ``SeedSequence([seed, index, 2])``), with the sensor noise and
    jitter seeded by ``SeedSequence([seed, index, 1])`` (both independent of the episode's
    start, target, spheres and pushes, so a campaign with and without a variant draws the
    same episodes)."""
    v = config.variant
    noise_seed = int(np.random.SeedSequence([config.seed, index, 1]).generate_state(1)[0])
    if config.draw_plant:
        rng = np.random.default_rng(np.random.SeedSequence([config.seed, index, 2]))
        d = abs(v.mass_scale - 1.0)
        v = dataclasses.replace(v, payload_kg=float(rng.uniform(0.0, v.payload_kg)),
                                mass_scale=float(rng.uniform(1.0 - d, 1.0 + d)))
    return dataclasses.replace(v, noise_seed=noise_seed)


# --------------------------------------------------------------------------- the campaign
def _copy_models(paths: dict[str, Path], dst: Path, profile: Any) -> None:
    """Copy the model files into ``dst`` under the profile's file names."""
    dst.mkdir(parents=True, exist_ok=True)
    for which, p in paths.items():
        name = profile.model_file(which)
        target = dst / name
        if target.is_file() and sha256_file(target) == sha256_file(p):
            continue
        tmp = dst / f".{name}.{os.getpid()}.tmp"
        shutil.copyfile(p, tmp)
        os.replace(tmp, target)


def _check_models(config: CampaignConfig) -> dict[str, Path]:
    """The model files, checked to exist and to be the robot's (user errors otherwise)."""
    from boundary_learn import load_model

    paths = config.model_paths()
    robot = config.robot_profile().robot()
    for which, p in paths.items():
        if not p.is_file():
            hint = (f"--{which}-model" if getattr(config, f"{which}_model") else "--model-dir")
            raise ModelNotFoundError(f"model file {p} not found (the campaign needs the "
                                     f"{which.upper()} model); check {hint}")
        m = load_model(p, robot=robot, joint_names=list(robot.joint_names))
        if getattr(m, "kind", which) != which:
            raise ConfigError(f"{p} holds a {m.kind!r} model, expected {which!r}")
    return paths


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


def usable_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


#: Keys every finished episode's metrics.json has (what the campaign's summary reads).
_EPISODE_KEYS = ("episode", "flags", "steps", "qp_fallback_steps", "truth_source")
#: Flags every finished episode's metrics.json has (:func:`_flags`).
_FLAG_KEYS = ("true_self_collision", "sphere_penetration", "joint_limit_violation",
              "velocity_limit_violation", "acceleration_limit_violation",
              "torque_limit_violation", "torque_rate_violation", "reflex", "settled", "fallback")
#: Arrays every episode's log.npz has.
_LOG_KEYS = ("t", "q", "dq", "tau")


def _read_json(p: Path) -> tuple[Any, str | None]:
    """(content, None), or (None, what is wrong: "empty", "not valid JSON (…)", …)."""
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        return None, "not text"
    except OSError as e:
        return None, f"unreadable ({e.strerror or e})"
    if not text.strip():
        return None, "empty"
    try:
        return json.loads(text), None
    except json.JSONDecodeError as e:
        return None, f"not valid JSON ({e.msg} at byte {e.pos}: truncated?)"


def read_episode(out: str | Path, index: int, n_joints: int | None = None
                 ) -> tuple[dict[str, Any] | None, str | None]:
    """Episode ``index`` of the campaign in ``out``: ``(metrics, None)`` when it is finished and
    intact, ``(None, None)`` when it was not run (no ``metrics.json``), ``(None, why)`` when it
    is damaged: ``metrics.json`` does not parse or lacks what the summary needs, or ``log.npz``
    is missing, does not open, fails its CRC or lacks its arrays (``t``, ``q``, ``dq``, ``tau``;
    ``q`` with ``n_joints`` columns when given)."""
    d = episode_dir(out, index)
    mp = d / "metrics.json"
    if not mp.exists():
        return None, None
    m, why = _read_json(mp)
    if why is not None:
        return None, f"metrics.json is {why}"
    if not isinstance(m, dict):
        return None, "metrics.json is not a JSON object"
    missing = [k for k in _EPISODE_KEYS if k not in m]
    ep = m.get("episode")
    flags = m.get("flags")
    if missing:
        return None, f"metrics.json lacks {', '.join(missing)}"
    if not isinstance(ep, dict) or ep.get("index") != index or not isinstance(
            ep.get("spheres"), list) or not isinstance(ep.get("pushes"), list):
        return None, "metrics.json describes another episode (or none)"
    if not isinstance(flags, dict) or any(k not in flags for k in _FLAG_KEYS):
        return None, "metrics.json has incomplete violation flags"
    try:
        int(m["steps"]), int(m["qp_fallback_steps"])
    except (TypeError, ValueError):
        return None, "metrics.json has no step counts"
    lp = d / "log.npz"
    if not lp.is_file():
        return None, "log.npz is missing"
    try:
        with np.load(lp, allow_pickle=False) as z:
            absent = [k for k in _LOG_KEYS if k not in z.files]
            if absent:
                return None, f"log.npz lacks {', '.join(absent)}"
            arrays = {k: z[k] for k in z.files}  # reads every member: checks each CRC
    except Exception as e:  # zipfile.BadZipFile, EOFError, ValueError, OSError, ...
        return None, f"log.npz does not open ({type(e).__name__}: {str(e)[:80] or 'truncated'})"
    t, q = arrays["t"], arrays["q"]
    if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.shape[0] or (
            n_joints is not None and q.shape[1] != n_joints):
        return None, "log.npz has inconsistent arrays"
    return m, None


@dataclass
class CampaignFolder:
    """What :func:`check_campaign_folder` found in a campaign folder (nothing written yet).

    Attributes:
        out: the folder.
        state: ``"new"`` (absent or empty), ``"resume"`` (campaign.json of this configuration),
            ``"rebuild"`` (campaign.json damaged or missing; the finished episodes record this
            configuration, or none is finished), ``"replace"`` (another campaign, ``force``).
        finished: indices of the finished, intact episodes (< episodes).
        damaged: index → why, for episodes to re-run.
        note: why campaign.json is rebuilt (``state == "rebuild"``).
    """

    out: Path
    state: str
    finished: list[int]
    damaged: dict[int, str]
    note: str = ""

    def todo(self, episodes: int) -> list[int]:
        """Episodes to run: every index not finished (damaged ones included)."""
        done = set(self.finished)
        return [i for i in range(episodes) if i not in done]

    def damaged_line(self) -> str | None:
        """One warning line naming the damaged episodes (None: none)."""
        if not self.damaged:
            return None
        items = [f"episode-{i:04d} ({why})" for i, why in sorted(self.damaged.items())]
        shown = "; ".join(items[:5]) + (f"; … {len(items) - 5} more" if len(items) > 5 else "")
        return (f"{len(items)} damaged episode(s) in {self.out} will be re-run (finished ones "
                f"are kept): {shown}")


def _episode_indices(out: Path) -> list[int]:
    idx = []
    for p in out.glob("episode-*"):
        tail = p.name.removeprefix("episode-")
        if p.is_dir() and tail.isdigit():
            idx.append(int(tail))
    return sorted(idx)


def _fp_diff(old: Any, new: dict[str, Any]) -> list[str]:
    old = old if isinstance(old, dict) else {}
    return sorted(k for k in set(new) | set(old) if old.get(k) != new.get(k))


def check_campaign_folder(out: str | Path, fingerprint: dict[str, Any], episodes: int, *,
                          force: bool = False, n_joints: int | None = None) -> CampaignFolder:
    """Validate a campaign folder before anything in it is written.

    ``campaign.json`` must be this configuration's (``fingerprint``) — another one is refused
    (:class:`CampaignMismatchError`) unless ``force``. A ``campaign.json`` that is damaged (not
    JSON, truncated, no fingerprint) or missing beside episode folders is rebuilt when the
    finished episodes record this configuration (``campaign_fingerprint`` in their metrics) or
    none is finished; refused otherwise (with what to do). Every episode < ``episodes`` is read
    (:func:`read_episode`): damaged ones are listed for re-running, finished ones kept. A folder
    holding anything else is never touched, not even with ``force``.
    """
    out = Path(out)
    new = json.loads(json.dumps(fingerprint))
    if out.exists() and not out.is_dir():
        raise CampaignMismatchError(f"--out {out} is a file, not a folder; choose another --out")
    if not out.exists() or not any(out.iterdir()):
        return CampaignFolder(out, "new", [], {})
    cj = out / "campaign.json"
    indices = _episode_indices(out)
    if not cj.exists() and not indices:
        raise CampaignMismatchError(
            f"{out} holds files that are not a campaign; --force only replaces a campaign "
            "folder, choose another --out")
    damaged_note = ""
    if cj.exists():
        content, why = _read_json(cj)
        old = content.get("fingerprint") if isinstance(content, dict) else None
        if why is None and not isinstance(old, dict):
            why = "without a configuration fingerprint"
        if why is None:
            if old == new:
                return _episodes_state(out, "resume", new, episodes, n_joints)
            diff = _fp_diff(old, new)
            return _mismatch(out, "a campaign made with another configuration, other models or "
                             f"other code (differs in: {', '.join(diff)})", force, episodes)
        damaged_note = f"{cj} is damaged ({why})"
    else:
        damaged_note = f"{cj} is missing beside {len(indices)} episode folder(s)"
    # campaign.json damaged or missing: recover the configuration from the episodes
    recorded: list[Any] = []
    unrecorded = 0
    for i in indices:
        m, _why = read_episode(out, i, n_joints)
        if m is None:
            continue
        fp = m.get("campaign_fingerprint")
        if isinstance(fp, dict):
            recorded.append(fp)
        else:
            unrecorded += 1
    others = [fp for fp in recorded if fp != new]
    if others:
        diff = _fp_diff(others[0], new)
        return _mismatch(out, f"a campaign made with another configuration ({damaged_note}; "
                         f"its episodes differ in: {', '.join(diff)})", force, episodes)
    if unrecorded:
        if force:
            return _mismatch(out, damaged_note, True, episodes)
        raise CampaignMismatchError(
            f"{damaged_note}, and its {unrecorded} finished episode(s) do not record which "
            "configuration made them, so campaign.json cannot be rebuilt: restore campaign.json, "
            "choose another --out, or pass --force to delete the episodes and start over")
    how = (f"rebuilt from its {len(recorded)} finished episode(s) (same configuration)"
           if recorded else "no episode was finished: starting the campaign afresh")
    st = _episodes_state(out, "rebuild", new, episodes, n_joints)
    st.note = f"{damaged_note}: {how}"
    return st


def _episodes_state(out: Path, state: str, fp: dict[str, Any], episodes: int,
                    n_joints: int | None) -> CampaignFolder:
    finished: list[int] = []
    damaged: dict[int, str] = {}
    for i in range(episodes):
        if not episode_dir(out, i).exists():
            continue
        m, why = read_episode(out, i, n_joints)
        if m is not None:
            rec = m.get("campaign_fingerprint")
            if isinstance(rec, dict) and rec != fp:
                damaged[i] = "made with another configuration"
            else:
                finished.append(i)
        elif why is not None:
            damaged[i] = why
    return CampaignFolder(out, state, finished, damaged)


def _mismatch(out: Path, what: str, force: bool, episodes: int) -> CampaignFolder:
    if not force:
        raise CampaignMismatchError(
            f"{out} holds {what}; use another --out, or --force to delete it and start over")
    return CampaignFolder(out, "replace", [], {})


def _clear_campaign(out: Path) -> None:
    """Delete a campaign's files from ``out`` (``force``): episodes, models, figures and
    campaign.json — nothing else."""
    for p in out.glob("episode-*"):
        if p.is_dir():
            shutil.rmtree(p)
    for p in (out / "models", out / "figures"):
        if p.is_dir():
            shutil.rmtree(p)
    (out / "campaign.json").unlink(missing_ok=True)


def _worker(config: CampaignConfig, index: int, out: str, model_dir: str,
            fingerprint: dict[str, Any] | None = None) -> tuple[int, dict[str, Any]]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return index, run_episode(config, index, out, model_dir=model_dir, fingerprint=fingerprint)


def _summary(m: dict[str, Any]) -> dict[str, Any]:
    ep = m["episode"]
    s: dict[str, Any] = {"index": ep["index"], "kind": ep["kind"],
                         "spheres": len(ep["spheres"]),
                         "max_push_N": max((float(np.linalg.norm(p["force_N"]))
                                            for p in ep["pushes"]), default=0.0)}
    s.update({k: m.get(k) for k in SUMMARY_KEYS})
    s["flags"] = m["flags"]
    s["wall_s"] = m.get("wall_s")
    return s


def aggregate(summaries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Campaign totals from per-episode summaries (see :data:`AGGREGATE_KEYS`)."""
    def count(flag: str) -> int:
        return sum(bool(s["flags"].get(flag)) for s in summaries)

    def both(flag: str, feasible: bool) -> tuple[int, int]:
        """(episodes with ``flag`` among those whose target_feasible is ``feasible``, those)."""
        group = [s for s in summaries if s["flags"].get("target_feasible") is feasible]
        return sum(bool(s["flags"].get(flag)) for s in group), len(group)

    steps = sum(int(s["steps"]) for s in summaries)
    # fallbacks are commands: their share of the commands (= plant ticks at a 1-ms period)
    commands = sum(int(s.get("control_steps") or s["steps"]) for s in summaries)
    fb = sum(int(s["qp_fallback_steps"]) for s in summaries)

    def total(key: str) -> float | None:
        vals = [float(s[key]) for s in summaries if s.get(key) is not None]
        return sum(vals) if vals else None
    n = len(summaries)

    def worst(key: str, lowest: bool) -> dict[str, Any] | None:
        vals = [(s[key], s["index"]) for s in summaries if s.get(key) is not None]
        if not vals:
            return None
        v, i = (min if lowest else max)(vals)
        return {"value": v, "episode": i}

    by_kind: dict[str, int] = {}
    for s in summaries:
        for k, v in (s.get("reflex_steps_by_kind") or {}).items():
            by_kind[k] = by_kind.get(k, 0) + (int(v) > 0)
    reached_f, n_f = both("reached_target", True)
    eq_i, n_i = both("constrained_equilibrium", False)
    return {
        "episodes": n,
        "true_self_collision_episodes": count("true_self_collision"),
        "sphere_penetration_episodes": count("sphere_penetration"),
        "joint_limit_violation_episodes": count("joint_limit_violation"),
        "velocity_limit_violation_episodes": count("velocity_limit_violation"),
        "acceleration_limit_violation_episodes": count("acceleration_limit_violation"),
        "torque_limit_violation_episodes": count("torque_limit_violation"),
        "torque_rate_violation_episodes": count("torque_rate_violation"),
        "reflex_episodes": count("reflex"),
        "reflex_episodes_by_kind": by_kind,
        "settled_episodes": count("settled"),
        "settled_fraction": count("settled") / n if n else None,
        "fallback_episodes": count("fallback"),
        "fallback_steps": fb,
        "steps": steps,
        "fallback_step_fraction": fb / commands if commands else None,
        "control_steps": commands,
        "qp_positive_work_J": total("qp_positive_work_J"),
        "fallback_positive_work_J": total("fallback_positive_work_J"),
        "non_dissipative_fallback_commands": total("non_dissipative_fallback_commands"),
        "floor_penetration_episodes": count("floor_penetration"),
        "hard_violation_episodes": count("hard_violation"),
        "reached_target_episodes": count("reached_target"),
        "constrained_equilibrium_episodes": count("constrained_equilibrium"),
        "feasible_target_episodes": n_f,
        "infeasible_target_episodes": n_i,
        "reached_feasible_target_episodes": reached_f,
        "reached_feasible_target_fraction": reached_f / n_f if n_f else None,
        "equilibrium_infeasible_target_episodes": eq_i,
        "equilibrium_infeasible_target_fraction": eq_i / n_i if n_i else None,
        "worst": {
            "min_self_distance_m": worst("true_min_self_distance_m", True),
            "min_sphere_clearance_m": worst("true_min_obstacle_clearance_m", True),
            "min_joint_limit_margin_rad": worst("min_joint_limit_margin_rad", True),
            "max_joint_speed_ratio": worst("max_joint_speed_ratio", False),
            "max_joint_acceleration_ratio": worst("max_joint_acceleration_ratio", False),
            "max_torque_ratio": worst("max_torque_ratio", False),
            "max_torque_rate_Nm_s": worst("max_torque_rate_Nm_s", False),
            "max_final_position_error_m": worst("final_position_error_m", False),
            "max_fallback_positive_work_J": worst("fallback_positive_work_J", False),
            "min_floor_clearance_m": worst("true_min_floor_clearance_m", True),
        },
    }


def prepare_campaign(config: CampaignConfig, out: str | Path, *, force: bool = False
                     ) -> tuple[dict[str, Path], dict[str, Any], CampaignFolder]:
    """Every check of :func:`run_campaign`, nothing written: (model paths, fingerprint, what the
    folder holds). Raises what :func:`run_campaign` raises before its first write."""
    config.validate()
    paths = _check_models(config)
    sha = {k: sha256_file(p) for k, p in paths.items()}
    fp = config.fingerprint(sha)
    n = config.robot_profile().robot().n_joints
    return paths, fp, check_campaign_folder(out, fp, config.episodes, force=force, n_joints=n)


def run_campaign(config: CampaignConfig, out: str | Path, *, force: bool = False,
                 progress: Callable[[int, int, dict[str, Any] | None], None] | None = None,
                 warn: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run (or resume) a campaign into ``out``; return ``campaign.json``'s content.

    The folder is validated before anything in it is written (:func:`check_campaign_folder`):
    damaged episodes are re-run (one ``warn`` line names them), finished ones kept; a damaged
    ``campaign.json`` is rebuilt from the episodes or refused. ``campaign.json`` is rewritten
    only when the run is complete (a new campaign gets a ``"running"`` header first), atomically.

    Args:
        config: what to draw and run (validated here).
        out: campaign folder (created). Finished episodes in it are kept and skipped.
        force: delete a different campaign found in ``out`` instead of refusing.
        progress: called as ``progress(done, total, episode_summary)`` once before the first
            episode (summary None) and after each finished one.
        warn: called with one line per warning (damaged episodes, a rebuilt campaign.json);
            default :func:`warnings.warn`.

    Raises:
        ConfigError: bad values. ModelNotFoundError / RobotMismatchError: model files.
        CampaignMismatchError: ``out`` holds another campaign (and not ``force``), or a damaged
            one that cannot be rebuilt.
    """
    if warn is None:
        import warnings

        def warn(msg: str) -> None:
            warnings.warn(msg, stacklevel=3)

    out = Path(out)
    paths, fp, folder = prepare_campaign(config, out, force=force)
    # ---- every check passed: from here on the folder is written
    if folder.state == "replace":
        _clear_campaign(out)
    if folder.note:
        warn(folder.note)
    line = folder.damaged_line()
    if line:
        warn(line)
    out.mkdir(parents=True, exist_ok=True)
    _copy_models(paths, out / "models", config.robot_profile())
    model_dir = out / "models"
    t0 = time.perf_counter()
    header = {"config": config.to_dict(), "fingerprint": fp, "status": "running",
              "models": {k: str(p) for k, p in paths.items()}}
    if folder.state != "resume":  # a finished campaign.json stays until this run is complete
        _write_json(out / "campaign.json", header)
    todo = folder.todo(config.episodes)
    for i in todo:
        if i in folder.damaged:  # no longer "finished" until its rerun writes metrics.json
            (episode_dir(out, i) / "metrics.json").unlink(missing_ok=True)
    done = config.episodes - len(todo)
    if progress:
        progress(done, config.episodes, None)
    workers = max(1, min(config.workers, usable_cpus(), len(todo) or 1))
    if workers == 1 or len(todo) <= 1:
        for i in todo:
            m = run_episode(config, i, out, model_dir=model_dir, fingerprint=fp)
            done += 1
            if progress:
                progress(done, config.episodes, _summary(m))
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(_worker, config, i, str(out), str(model_dir), fp) for i in todo]
            for fu in as_completed(futs):
                _, m = fu.result()
                done += 1
                if progress:
                    progress(done, config.episodes, _summary(m))
    n_joints = config.robot_profile().robot().n_joints
    metrics: list[dict[str, Any]] = []
    for i in range(config.episodes):
        mi, why = read_episode(out, i, n_joints)
        if mi is None:  # pragma: no cover - written by this run a moment ago
            raise CampaignMismatchError(f"{episode_dir(out, i)}: {why or 'not written'} after "
                                        "the run (was the folder changed meanwhile?); re-run "
                                        "the same command")
        metrics.append(mi)
    summaries = [_summary(m) for m in metrics]
    agg = aggregate(summaries)
    prof = config.robot_profile()
    limits = prof.arm_limits().to_dict()
    result = dict(header, status="finished", seed=config.seed, aggregate=agg, arm_limits=limits,
                  robot=prof.name,
                  episodes=summaries, workers_used=workers, ran_episodes=len(todo),
                  runtime_s=time.perf_counter() - t0,
                  truth_source=sorted({m["truth_source"] for m in metrics}))
    _write_json(out / "campaign.json", result)
    return result


def _write_json(p: Path, obj: Any) -> None:
    from boundary_learn.simulation.output import _jsonable

    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(_jsonable(obj), indent=2) + "\n")
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)

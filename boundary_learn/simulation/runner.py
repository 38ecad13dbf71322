"""Run one scenario: MuJoCo (or Pinocchio) plant, the R-CBF-QP at 1 kHz on the Pinocchio model,
external forces from the schedule, exact-geometry ground truth, metrics.

Passivity balance (paper remark 1, DESIGN.md): with storage S = ½q̇ᵀHq̇ + λ₁P(x) (J; λ₁ the damping
eigenvalue along f, P the DS potential), the nominal law gives Ṡ ≤ Fₑₓₜᵀẋ. Over each maximal run
of consecutive steps whose torque equals the passive law's (no constraint active, no fallback,
no saturation) we accumulate  Σ Fₑₓₜ,ₖᵀ(xₖ₊₁ − xₖ) − (S(end) − S(start))  (exact work of the
piecewise-constant force) and report its minimum over all runs and times.

What a real arm would refuse (checked on EVERY 1-ms control step, not only the decimated log),
against the robot profile's limits (:meth:`boundary_learn.robot.profile.RobotProfile.arm_limits`:
the ``[limits]`` table, e.g. the Franka's published one, over the URDF's ``velocity``/``effort``):

* position: q outside [q⁻, q⁺] (URDF limits, rad);
* velocity: |q̇ᵢ| > v_maxᵢ (rad/s);
* acceleration: |q̈ᵢ| > a_maxᵢ (rad/s²), q̈ by finite difference (q̇ₖ − q̇ₖ₋₁)/Δt of the plant's
  velocities at consecutive control steps;
* torque: |τᵢ| > τ_maxᵢ (N·m) of the commanded torque;
* torque rate: |τₖ,ᵢ − τₖ₋₁,ᵢ|/Δt > τ̇_maxᵢ (N·m/s) of the commanded torque. Before the first
  step the arm is taken to hold τ₋₁ = G(q₀) (a Franka in its gravity-compensated idle state),
  which is also what the controller is told its last command was.

A step is a *reflex step* when any of these is exceeded (relative tolerance 1e-9 for round-off).
Exact-geometry self distance and sphere clearance are evaluated on every control step too.

:func:`simulate` runs in four phases, each its own function: :func:`build_run` (robot, profile,
models, controller, plant, initial state), :func:`run_steps` (the 1-kHz loop: state, QP,
passivity balance, log), :func:`step_checks` (exact geometry and the arm's limits on every
recorded step) and :func:`run_metrics` (``metrics.json``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.simulation.claims import HARD_ROWS, hard_violation_steps
from boundary_learn.simulation.claims import LIMIT_RTOL as _LIMIT_RTOL
from boundary_learn.simulation.ds import SaturatedLinearDS
from boundary_learn.simulation.ground_truth import GroundTruth
from boundary_learn.simulation.models import SCA_FORMS, load_models, model_path
from boundary_learn.simulation.plant import make_plant
from boundary_learn.simulation.scenarios import Scenario
from boundary_learn.simulation.spec import (
    RunSpec,
    controller_constraints,
    profile_for,
    run_spec,
)
from boundary_learn.simulation.variants import PlantVariant, Sensor

if TYPE_CHECKING:
    from boundary_learn.control.observer import MomentumObserver

__all__ = ["HARD_ROWS", "RunSetup", "SimulationResult", "StepRecord", "arm_limit_checks",
           "build_run", "hard_violation_steps", "initial_configuration", "profile_for",
           "run_metrics", "run_steps", "settling", "simulate", "step_checks"]

DT = 1e-3  #: control period (s): 1 kHz

#: ‖q̇‖ (rad/s) below which the arm counts as settled (over the whole last second of a run)
SETTLED_SPEED = 0.05
SETTLED_WINDOW_S = 1.0
#: ‖x − x*‖ (m) within which a settled run has reached its target (else it rests at a
#: constrained equilibrium: held by a constraint short of x*)
REACHED_TOLERANCE_M = 0.02
#: an acceleration excess this soon (s) after the external force changed counts as "at a push
#: edge": a force step on the EE accelerates the arm before any torque inside the 1-N·m/ms rate
#: box can answer it
PUSH_EDGE_WINDOW_S = 0.01


@dataclass
class SimulationResult:
    """Everything one run produced.

    Attributes:
        scenario: the scenario that was run (with its final duration and constraints).
        metrics: the ``metrics.json`` content (see :func:`simulate`).
        log: arrays at every logged step: ``t`` (s), ``q``, ``dq``, ``x`` (m), ``tau`` (N·m),
            ``f_ext`` (N), ``h_<constraint>`` (min over rows), ``mi`` (m³), ``storage`` (J),
            ``balance`` (J, running passivity balance, NaN where not passive), ``passive`` (bool),
            ``fallback`` (level), ``self_distance`` (m), ``obstacle_clearance`` (m, min over
            bodies, per obstacle), ``joint_margin`` (rad, min over joints), ``max_speed_ratio``
            and ``max_torque_rate_Nm_s`` (max of |q̇ᵢ|/v_maxᵢ and |τ̇ᵢ| over the control steps
            since the previous log sample), ``floor_clearance`` (m, lowest moving link over the
            floor; ``table_clearance`` with a table box).
    """

    scenario: Scenario
    metrics: dict[str, Any]
    log: dict[str, np.ndarray] = field(default_factory=dict)


def initial_configuration(scenario: Scenario, dyn: Any, lower: np.ndarray,
                          upper: np.ndarray) -> np.ndarray:
    """``scenario.q0``, or — if ``x0`` is set — damped-least-squares IK from q0 to x0 (m),
    kept 0.1 rad inside the joint limits."""
    q = np.array(scenario.q0, dtype=float)
    if scenario.x0 is None:
        return q
    target = np.asarray(scenario.x0, dtype=float)
    lo, hi = lower + 0.1, upper - 0.1
    zero = np.zeros_like(q)
    for _ in range(200):
        st = dyn.compute(q, zero)
        e = target - st.x
        if np.linalg.norm(e) < 1e-6:
            break
        J = st.J
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), e)
        q = np.clip(q + dq, lo, hi)
    return q


def after_force_change(f: np.ndarray, window: int) -> np.ndarray:
    """(N + 1,) bool: step k follows a change of the external force by 1 … ``window`` steps.

    ``f`` (N + 1, 3) is the force (N) applied from each control step on; it changes at step j
    when f[j] ≠ f[j − 1], and the new force first shows in the velocity of step j + 1.
    """
    n = f.shape[0]
    edge = np.r_[False, np.any(np.diff(f, axis=0) != 0.0, axis=1)]
    return np.convolve(edge.astype(float), np.r_[0.0, np.ones(window)])[:n] > 0


def arm_limit_checks(q: np.ndarray, dq: np.ndarray, tau: np.ndarray, tau_hold: np.ndarray,
                     limits: Any, lower: np.ndarray, upper: np.ndarray,
                     dt: float) -> dict[str, Any]:
    """What a real arm would refuse, on every control step (see the module docstring).

    Args:
        q, dq: (N + 1, n) joint positions (rad) and velocities (rad/s) at every control step.
        tau: (N, n) commanded torques (N·m); step k applies tau[k] from q[k], dq[k].
        tau_hold: (n,) torque held before the first command (N·m; gravity).
        limits: an :class:`~boundary_learn.robot.limits.ArmLimits`.
        lower, upper: (n,) joint position limits (rad).
        dt: control period (s).

    Returns the metrics ``max_joint_speed_ratio``, ``max_joint_acceleration_ratio``,
    ``max_torque_ratio``, ``max_torque_rate_Nm_s``, ``max_torque_rate_ratio``,
    ``reflex_steps`` (steps with any limit exceeded), ``reflex_steps_by_kind`` (``position``,
    ``velocity``, ``acceleration``, ``torque``, ``torque_rate``) and, for the log, the per-step
    ``_speed_ratio`` and ``_torque_rate_Nm_s`` (N + 1,) arrays (step 0 has no rate: 0).
    """
    N = tau.shape[0]
    one = 1.0 + _LIMIT_RTOL
    speed = np.abs(dq) / limits.velocity  # (N + 1, n); inf limit → 0
    acc = np.abs(np.diff(dq, axis=0)) / dt / limits.acceleration  # (N, n), into step k + 1
    torque = np.abs(tau) / limits.torque
    rate = np.abs(np.diff(np.vstack((tau_hold[None, :], tau)), axis=0)) / dt  # (N, n)
    rate_ratio = rate / limits.torque_rate
    tol = 1e-9 * np.maximum(1.0, np.abs(upper - lower))
    pos = ((q < lower - tol) | (q > upper + tol)).any(axis=1)  # (N + 1,)
    kinds = {
        "position": pos,
        "velocity": (speed > one).any(axis=1),
        "acceleration": np.r_[False, (acc > one).any(axis=1)],
        "torque": np.r_[(torque > one).any(axis=1), False],
        "torque_rate": np.r_[(rate_ratio > one).any(axis=1), False],
    }
    reflex = np.zeros(N + 1, dtype=bool)
    for v in kinds.values():
        reflex |= v

    def mx(a: np.ndarray) -> float:
        return float(a.max()) if a.size else 0.0

    rate_max = rate.max(axis=1) if N else np.zeros(0)
    return {
        "max_joint_speed_ratio": mx(speed),
        "max_joint_acceleration_ratio": mx(acc),
        "max_torque_ratio": mx(torque),
        "max_torque_rate_Nm_s": mx(rate),
        "max_torque_rate_ratio": mx(rate_ratio),
        "reflex_steps": int(reflex.sum()),
        "reflex_steps_by_kind": {k: int(v.sum()) for k, v in kinds.items()},
        "_speed_ratio": speed.max(axis=1),
        "_acceleration_excess": kinds["acceleration"],
        "_torque_rate_Nm_s": np.r_[0.0, rate_max],
    }


@dataclass
class RunSetup:
    """Everything :func:`build_run` builds before the first control step.

    Attributes:
        scenario: what is run. robot, profile: the arm and its profile.
        limits: the arm's physical limits (:class:`~boundary_learn.robot.limits.ArmLimits`).
        gt: exact-geometry ground truth. cfg: the controller configuration actually used.
        dyn: Pinocchio dynamics (the controller's model). ds: the speed-capped linear DS.
        ctrl: the R-CBF-QP controller. sim: the plant, reset to ``q0``. q0: (n,) start (rad).
        sca, jsdf: the learned models (None when the scenario does not use them).
        model_dir, sca_form: the model folder searched first (None: the bundled models only)
            and the SCA form (for the metrics).
        model_files: {kind: path} of the model files used.
        eca_margin: what C3's ε is made of (:func:`eca_margin_info`; None without a JSDF).
        variant: the :class:`~boundary_learn.simulation.variants.PlantVariant` (how the plant
            and the sensors differ from the controller's model; nominal by default).
        observer: the momentum observer whose estimate the controller gets as τ_ext (None:
            ``external_torque_estimate`` decides, J(q)ᵀF of the known push or nothing).
    """

    scenario: Scenario
    robot: Any
    profile: Any
    limits: Any
    gt: GroundTruth
    cfg: Any
    dyn: Any
    ds: SaturatedLinearDS
    ctrl: Any
    sim: Any
    q0: np.ndarray
    sca: Any
    jsdf: Any
    model_dir: Path | None
    sca_form: str
    model_files: dict[str, str]
    arm_limits_in_controller: bool
    external_torque_estimate: bool
    evaluator: str = "numpy"  #: evaluator back-end of the learned models: "numpy" | "c"
    eca_margin: dict[str, Any] | None = None
    variant: PlantVariant = field(default_factory=PlantVariant)
    observer: MomentumObserver | None = None
    spec: RunSpec | None = None  #: the run specification it was built from


def build_run(run: RunSpec | Scenario, /, **options: Any) -> RunSetup:
    """Phase 1 of :func:`simulate`: models, controller, plant and initial state for the
    :class:`~boundary_learn.simulation.spec.RunSpec` ``run`` (or a scenario and the spec's
    fields as keywords). The controller's ε_SA is ``scenario.sa_floor``; without ``config`` its
    damping is ``scenario.damping``, ε_SCA the SCA model's (certified, else
    zero-false-negative) margin and ε_ECA the config's clearance plus the JSDF model's certified
    margin when its file carries one (:mod:`boundary_learn.certify.jsdf`; recorded as
    ``eps_external_collision``).

    With a ``variant`` whose control period is longer than the 1-ms plant tick, the
    controller's Δt is that period and its torque-rate box is scaled so that one command
    changes τ by at most τ̇_max·(1 ms): the plant sees the whole change within one tick."""
    from boundary_learn.control import PinocchioDynamics

    spec = run_spec(run, **options).resolved()
    scenario, robot, prof = spec.scenario, spec.robot, spec.profile
    assert robot is not None and prof is not None and not isinstance(prof, str)
    limits = prof.arm_limits(robot)
    names = spec.constraint_names()
    controller_constraints(names)  # unknown names: one error, before any model is read
    _check_fits(scenario, robot)
    gt = spec.ground_truth or GroundTruth(robot)
    sca, jsdf, files = _run_models(spec, names)
    variant = spec.variant or PlantVariant()
    cfg = _controller_config(spec, sca, jsdf, variant)
    dyn = PinocchioDynamics.from_robot(robot)
    ctrl = _controller(spec, cfg, limits, variant, sca, jsdf, names)
    sim = make_plant(spec.plant, robot, scenario.obstacles, dt=DT, variant=variant)
    q0 = initial_configuration(scenario, dyn, np.asarray(robot.lower, dtype=float),
                               np.asarray(robot.upper, dtype=float))
    sim.reset(q0)
    observer = None
    if spec.observer_gain is not None:
        from boundary_learn.control.observer import MomentumObserver

        observer = MomentumObserver(robot.n_joints, spec.observer_gain,
                                    limit=np.asarray(limits.torque, dtype=float))
    model_dir = None if spec.model_dir is None else Path(spec.model_dir)
    return RunSetup(scenario, robot, prof, limits, gt, cfg, dyn, ctrl.ds, ctrl.qp, sim, q0, sca,
                    jsdf, model_dir, spec.sca_form, files, spec.arm_limits,
                    spec.external_torque_estimate, spec.evaluator,
                    eca_margin_info(jsdf, effective_eps(spec, cfg)["external_collision"],
                                    spec.config is None and "eps" not in
                                    spec.constraint_configs().get("external_collision", {}),
                                    scenario.obstacles),
                    variant, observer, spec)


def _check_fits(scenario: Scenario, robot: Any) -> None:
    """A scenario placed on another robot (its q0 has another length) is a one-line error."""
    from boundary_learn.errors import ConfigError

    if len(scenario.q0) != robot.n_joints:
        raise ConfigError(
            f"scenario {scenario.name}: q0 has {len(scenario.q0)} values, robot {robot.name} "
            f"has {robot.n_joints} joints (place the scenario with get_scenario(name, profile))")


def _run_models(spec: RunSpec, names: tuple[str, ...]) -> tuple[Any, Any, dict[str, str]]:
    """(sca, jsdf, {kind: file}) of the learned models the run's constraints need (C2's with
    ``self_collision``, C3's with ``external_collision``), in the spec's evaluator back-end."""
    prof, robot = spec.profile, spec.robot
    assert prof is not None and not isinstance(prof, str) and robot is not None, "resolved"
    need_sca, need_jsdf = "self_collision" in names, "external_collision" in names
    sca, jsdf = load_models(spec.model_dir, robot, sca=need_sca, jsdf=need_jsdf,
                            profile=prof, sca_form=spec.sca_form, sca_model=spec.sca_model,
                            jsdf_model=spec.jsdf_model)
    if spec.evaluator != "numpy":  # the compiled (generated C) back-end, same metadata, margins
        from boundary_learn.export.c.compiled import select_backend

        sca, jsdf = select_backend(sca, spec.evaluator), select_backend(jsdf, spec.evaluator)
    files = {}
    if need_sca:
        kind = SCA_FORMS[spec.sca_form]
        files[kind] = str(model_path(spec.model_dir, kind, prof, spec.sca_model))
    if need_jsdf:
        files["jsdf"] = str(model_path(spec.model_dir, "jsdf", prof, spec.jsdf_model))
    return sca, jsdf, files


def _controller_config(spec: RunSpec, sca: Any, jsdf: Any, variant: PlantVariant) -> Any:
    """The controller configuration of the run: the spec's (or the package default) with
    ε_SA = the scenario's MI floor and Δt = the control period; without an explicit config also
    the scenario's damping, ε_SCA = the SCA model's zero-false-negative margin (Γ > margin ⇒
    free on its test set; metres for the distance form) and ε_ECA = the clearance + the JSDF
    model's certified margin (its largest over-estimation of distance near the links,
    :mod:`boundary_learn.certify.jsdf`: Γ − r − ε ≥ 0 ⇒ true clearance ≥ the clearance)."""
    import dataclasses

    from boundary_learn.control import ControllerConfig

    explicit = spec.config is not None
    cfg = spec.config or ControllerConfig()
    cfg = dataclasses.replace(cfg, eps_sa=spec.scenario.sa_floor,
                              dt=variant.period_ticks * DT)
    if explicit:
        return cfg
    cfg = dataclasses.replace(cfg, damping=(spec.scenario.damping,) * 3)
    if sca is not None:
        cfg = dataclasses.replace(cfg, eps_sca=max(float(getattr(sca, "margin", 0.0)), 0.0))
    margin = getattr(jsdf, "certified_margin", None) if jsdf is not None else None
    if margin is not None:
        clearance = cfg.constraint_config("external_collision").eps
        cfg = dataclasses.replace(cfg, eps_eca=clearance + max(float(margin), 0.0))
    return cfg


@dataclass
class _Controller:
    """The run's task DS and its R-CBF-QP."""

    ds: SaturatedLinearDS
    qp: Any


def _controller(spec: RunSpec, cfg: Any, limits: Any, variant: PlantVariant, sca: Any,
                jsdf: Any, names: tuple[str, ...]) -> _Controller:
    """The speed-capped linear DS to x* and the R-CBF-QP with the run's constraints (names of
    the control registry, :func:`~boundary_learn.simulation.spec.controller_constraints`): the
    arm-limit rows of the profile when ``spec.arm_limits`` (the torque-rate box per plant tick:
    divided by the control period's ticks), the profile's floor and table for ``floor``, the
    spec's config overrides."""
    from boundary_learn.control import TorqueLimits, build_controller

    scenario, robot, prof = spec.scenario, spec.robot, spec.profile
    assert robot is not None
    ds = SaturatedLinearDS(list(scenario.x_star), scenario.ds_gain, scenario.max_speed)
    vel = limits.velocity if spec.arm_limits else None
    rate = limits.torque_rate if spec.arm_limits else None
    if rate is not None and variant.period_ticks > 1:  # per plant tick, not per command
        rate = np.asarray(rate, dtype=float) / variant.period_ticks
    acc = limits.acceleration if spec.arm_limits else None
    configs: dict[str, Any] = spec.constraint_configs()
    if "floor" in names:  # the profile's floor height and table box, unless the spec sets them
        from boundary_learn.control.constraints.floor import merge_floor_config

        configs["floor"] = merge_floor_config(prof, configs.get("floor"))
    obstacles = [(np.asarray(c, dtype=float), float(r)) for c, r in scenario.obstacles]
    qp = build_controller(
        ds,
        constraints=controller_constraints(names, velocity=vel, acceleration=acc,
                                           torque_rate=rate),
        constraint_configs=configs,
        lower=np.asarray(robot.lower, dtype=float),
        upper=np.asarray(robot.upper, dtype=float),
        torque_limits=TorqueLimits(-np.asarray(limits.torque, dtype=float),
                                   np.asarray(limits.torque, dtype=float)),
        velocity_limits=vel,
        torque_rate_limits=rate,
        acceleration_limits=acc,
        config=cfg,
        joint_names=list(robot.joint_names),
        robot=robot,
        sca=sca,
        jsdf=jsdf,
        obstacles=obstacles if jsdf is not None else (),
        eca_links=scenario.eca_links,
    )
    return _Controller(ds, qp)


def effective_eps(spec: RunSpec, cfg: Any) -> dict[str, float]:
    """Every built-in ECBF's margin ε as the run's controller uses it (the metrics' ``eps``):
    the spec's constraint override where it sets ``eps``, else the controller config's
    (:meth:`~boundary_learn.control.ControllerConfig.constraint_config`)."""
    over = spec.constraint_configs()
    return {n: float(over.get(n, {}).get("eps", cfg.constraint_config(n).eps))
            for n in ("joint_limits", "self_collision", "external_collision", "singularity")}


def eca_margin_info(jsdf: Any, eps: float, applied: bool,
                    obstacles: Any) -> dict[str, Any] | None:
    """What C3's ε (``eps``, m) is made of (the run's ``eps_external_collision`` metrics): the
    clearance, the JSDF model's certified margin (None: the file carries none), whether it was
    added, and whether its distance band covers every sphere radius of the run. None without a
    JSDF."""
    if jsdf is None:
        return None
    from boundary_learn.certify.jsdf import covers_radius

    cert = (getattr(jsdf, "meta", None) or {}).get("certification") or {}
    margin = getattr(jsdf, "certified_margin", None)
    band = ([cert["config"]["band_min_m"], cert["config"]["band_max_m"]]
            if margin is not None and "config" in cert else None)
    added = bool(applied and margin is not None)
    return {
        "eps_m": float(eps),
        "clearance_m": float(eps) - (max(float(margin or 0.0), 0.0) if added else 0.0),
        "certified_model_margin_m": None if margin is None else float(margin),
        "certified_margin_added": added,
        "certified_band_m": band,
        "band_covers_sphere_radii": (None if margin is None else
                                     all(covers_radius(cert, float(r)) for _, r in obstacles)),
    }


@dataclass
class StepRecord:
    """What :func:`run_steps` recorded.

    Attributes:
        q, dq: (N + 1, n) state at every control step (rad, rad/s). tau: (N, n) commands (N·m).
        level: (N,) QP fallback level per step. f: (N + 1, 3) external force applied from each
            step on (N). tau_hold: (n,) gravity held before the first command (N·m).
        log: the decimated log (see :class:`SimulationResult`), before the checks' columns.
        min_h: per barrier, min of h over all steps (inf: never evaluated).
        fallback_steps: steps with a fallback. step_us, qp_us: per-step times (µs).
        min_mi: min manipulability (m³). min_balance: min passivity balance (J; inf: none).
        n_passive: passive steps. x: (3,) final EE position (m).
        energy: the command's work and the every-tick passivity balance
            (:meth:`_Energy.metrics`).
    """

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    level: np.ndarray
    f: np.ndarray
    tau_hold: np.ndarray
    log: dict[str, np.ndarray]
    min_h: dict[str, float]
    fallback_steps: int
    step_us: list[float]
    qp_us: list[float]
    min_mi: float
    min_balance: float
    n_passive: int
    x: np.ndarray
    energy: dict[str, Any] = field(default_factory=dict)
    command_level: np.ndarray | None = None  #: fallback level of each command (not per tick)


def _measured_state(setup: RunSetup, sensor: Sensor, st_true: Any, f: np.ndarray,
                    tau_prev: np.ndarray | None, since_s: float, t: float) -> Any:
    """The state the controller gets at a command tick: the measured (q, q̇) (exact unless the
    variant adds noise), with τ_ext = J(q)ᵀF of the known push (``external_torque_estimate``;
    a wrist force sensor) and/or the momentum observer's estimate (of the rest when the push
    is known, of everything otherwise), or none."""
    import copy

    dyn = setup.dyn
    if sensor.exact:
        st = copy.copy(st_true)  # its τ_ext and G change below; the true state stays as read
    else:
        q_m, dq_m = sensor.measure(st_true.q, st_true.dq)
        st = dyn.compute(q_m, dq_m, t=t)
    known = (dyn.frame_jacobian(st.q)[:3].T @ f
             if setup.external_torque_estimate and np.any(f) else None)
    if setup.observer is not None:
        # with a known push the observer estimates only the rest (a wrist F/T sensor + the
        # arm's observer); without, everything the model does not explain
        r = setup.observer.update(st, tau_prev, since_s, known)
        st.tau_ext = r if known is None else known + r
        # the quasi-static model error, into the gravity the law compensates (all of it when
        # the push is measured; its nullspace part when not: MomentumObserver docstring)
        st.G = st.G + setup.observer.gravity_correction(
            None if setup.external_torque_estimate else st.J)
    elif known is not None:
        st.tau_ext = known
    return st


@dataclass
class _Energy:
    """Work the command does on the arm, accumulated over every plant tick from the true
    motion: W = Δqᵀ(τ − G(q)) (J) per tick, τ the command held over it (the work beyond gravity
    compensation, on the controller's model)."""

    qp_positive_J: float = 0.0  #: Σ max(0, Δqᵀ(τ − τ_ref)): what the QP's corrections inject
    fallback_positive_J: float = 0.0  #: Σ max(0, Δqᵀ(τ − G)) over fallback ticks
    fallback_net_J: float = 0.0  #: Σ Δqᵀ(τ − G) over fallback ticks
    fallback_peak_W: float = 0.0  #: max of q̇ᵀ(τ − G) on fallback ticks (W)
    balance_all_J: float = 0.0  #: Σ Fᵀ Δx − ΔS over EVERY tick (not only passive runs)
    min_balance_all_J: float = 0.0
    non_dissipative_fallback_commands: int = 0  #: fallback commands without the certificate
    #: Σ max(0, q̇ᵀ(τ − G))·T over fallback commands, q̇ as measured when the command was made
    #: (T: the control period): what the certificate bounds (0 unless a box had none)
    fallback_commanded_positive_J: float = 0.0

    def add(self, dq_step: np.ndarray, tau: np.ndarray, tau_ref: np.ndarray, G: np.ndarray,
            fallback: bool, dt: float) -> None:
        w_ref = float(dq_step @ (tau - tau_ref))
        self.qp_positive_J += max(0.0, w_ref)
        if fallback:
            w = float(dq_step @ (tau - G))
            self.fallback_positive_J += max(0.0, w)
            self.fallback_net_J += w
            self.fallback_peak_W = max(self.fallback_peak_W, w / dt)

    def metrics(self) -> dict[str, Any]:
        return {"qp_positive_work_J": self.qp_positive_J,
                "fallback_positive_work_J": self.fallback_positive_J,
                "fallback_net_work_J": self.fallback_net_J,
                "fallback_commanded_positive_work_J": self.fallback_commanded_positive_J,
                "fallback_peak_power_W": self.fallback_peak_W,
                "passivity_balance_all_steps_J": self.balance_all_J,
                "passivity_min_balance_all_steps_J": self.min_balance_all_J,
                "non_dissipative_fallback_commands": self.non_dissipative_fallback_commands}


@dataclass
class _Passivity:
    """The passivity balance over maximal runs of passive ticks (module docstring): with the
    previous tick's storage S₀, position x₀, force F₀ and whether its command was passive, a
    tick adds F₀ᵀ(x − x₀) − (S − S₀) — to the run's balance when that command was passive (else
    the run restarts at 0), and to the every-tick balance of :class:`_Energy` always."""

    balance: float = 0.0
    min_balance: float = np.inf
    prev: tuple[float, np.ndarray, np.ndarray, bool] | None = None  #: S, x, F, passive

    def add(self, S: float, x: np.ndarray, energy: _Energy) -> bool:
        """Account the tick that reached storage S at x; returns whether the previous tick's
        command was passive."""
        if self.prev is None:
            return False
        S0, x0, F0, was_passive = self.prev
        step_balance = float(F0 @ (x - x0)) - (S - S0)
        energy.balance_all_J += step_balance
        energy.min_balance_all_J = min(energy.min_balance_all_J, energy.balance_all_J)
        if was_passive:
            self.balance += step_balance
            self.min_balance = min(self.min_balance, self.balance)
        else:
            self.balance = 0.0
        return was_passive

    def remember(self, S: float, x: np.ndarray, f: np.ndarray, passive: bool) -> None:
        self.prev = (S, x.copy(), f, passive)


@dataclass
class _Commands:
    """Per-command bookkeeping: times (µs), fallback levels and counts, min h per barrier."""

    min_h: dict[str, float]
    step_us: list[float] = field(default_factory=list)
    qp_us: list[float] = field(default_factory=list)
    levels: list[int] = field(default_factory=list)
    fallback_steps: int = 0

    def record(self, diag: Any, t0: float, energy: _Energy, period_s: float) -> None:
        """One command's diagnostics (``t0``: when its tick began, perf_counter s); a fallback
        command's commanded positive work max(0, q̇ᵀ(τ − G))·T goes to ``energy``."""
        self.step_us.append((time.perf_counter() - t0) * 1e6)
        self.qp_us.append(diag.step_time_s * 1e6)
        self.levels.append(diag.fallback_level)
        if diag.fallback_level > 0:
            self.fallback_steps += 1
            energy.non_dissipative_fallback_commands += diag.dissipative is False
            energy.fallback_commanded_positive_J += max(0.0, diag.power_W) * period_s
        for n_, hv in diag.h.items():
            if hv.size:
                self.min_h[n_] = min(self.min_h[n_], float(np.min(hv)))


class _Log:
    """The decimated log of :class:`SimulationResult` (before the checks' columns)."""

    KEYS = ("t", "q", "dq", "x", "tau", "f_ext", "mi", "storage", "balance", "passive",
            "fallback")

    def __init__(self, barriers: list[str]) -> None:
        self.rows: dict[str, list[Any]] = {k: [] for k in self.KEYS}
        self.h: dict[str, list[float]] = {n: [] for n in barriers}

    def add(self, t: float, st: Any, tau: np.ndarray | None, f: np.ndarray, mi: float,
            S: float, balance: float, passive: bool, diag: Any, command: bool) -> None:
        """One sample; ``tau`` None (the final tick) logs NaN torques and level 0, ``command``
        whether this tick made a command (its h values are logged, else NaN)."""
        r = self.rows
        r["t"].append(t)
        r["q"].append(st.q.copy())
        r["dq"].append(st.dq.copy())
        r["x"].append(st.x.copy())
        r["tau"].append(tau.copy() if tau is not None else np.full(st.n, np.nan))
        r["f_ext"].append(f)
        r["mi"].append(mi)
        r["storage"].append(S)
        r["balance"].append(balance)
        r["passive"].append(passive)
        r["fallback"].append(diag.fallback_level if tau is not None else 0)
        for n_, col in self.h.items():
            hl = diag.h.get(n_) if command else None
            col.append(float(np.min(hl)) if hl is not None and hl.size else np.nan)

    def arrays(self) -> dict[str, np.ndarray]:
        log = {k: np.asarray(v) for k, v in self.rows.items()}
        log.update({f"h_{n_}": np.asarray(v) for n_, v in self.h.items()})
        return log


def _true_state(setup: RunSetup, k: int, f: np.ndarray, exact_cmd: bool) -> Any:
    """The plant's true state at tick k (the controller's state on a command tick with exact
    sensing and no observer: then τ_ext = J(q)ᵀF of the known push is filled in)."""
    sim, dyn = setup.sim, setup.dyn
    tau_ext = None
    if exact_cmd and setup.external_torque_estimate and np.any(f):
        tau_ext = dyn.frame_jacobian(sim.q)[:3].T @ f
    return dyn.compute(sim.q, sim.dq, tau_ext=tau_ext, t=k * DT)


def run_steps(setup: RunSetup, log_every: int = 10) -> StepRecord:
    """Phase 2 of :func:`simulate`: the loop over 1-ms plant ticks. A command tick (every tick,
    or every control period of the plant variant, with its jitter) reads the measured state,
    updates the observer, computes the Pinocchio state and the QP's torque; the plant holds the
    command until the next one. Every tick records the true state, the storage
    S = ½q̇ᵀHq̇ + λ₁P(x), the passivity balance (:class:`_Passivity`; also over every tick, not
    only passive runs) and the command's work (:class:`_Energy`), logs every ``log_every``-th
    tick (and the last), and steps the plant with (τ, F_ext)."""
    from boundary_learn.control import manipulability

    scenario, ctrl, sim, ds = setup.scenario, setup.ctrl, setup.sim, setup.ds
    lam1 = float(setup.cfg.damping[0])
    steps = round(scenario.duration_s / DT)
    n_j = len(setup.q0)
    sensor = Sensor(setup.variant, n_j)
    period_s = sensor.variant.period_ticks * DT
    exact_now = sensor.exact and setup.observer is None  # the true state is the measured one
    if setup.observer is not None:
        setup.observer.reset()
    # every plant tick's true state and held command, for the per-step limit and geometry checks
    q_all, dq_all = np.empty((steps + 1, n_j)), np.empty((steps + 1, n_j))
    tau_all, level_all = np.empty((steps, n_j)), np.zeros(steps, dtype=int)
    f_all = np.zeros((steps + 1, 3))
    names = [b.name for b in ctrl.barriers]
    cmds, log, energy, pas = _Commands({n: np.inf for n in names}), _Log(names), _Energy(), \
        _Passivity()
    min_mi, n_passive, last_cmd_tick = np.inf, 0, 0
    tau_hold, G_prev = np.zeros(n_j), np.zeros(n_j)
    tau: np.ndarray | None = None
    diag: Any = None
    for k in range(steps + 1):
        t0 = time.perf_counter()
        f = f_all[k] = scenario.forces.at(k * DT)
        final = k == steps
        due = not final and sensor.command_due(k)
        st = _true_state(setup, k, f, exact_now and due)
        q_all[k], dq_all[k] = st.q, st.dq
        if k == 0:
            tau_hold = st.G.copy()  # the arm holds gravity before the first command
        if k > 0 and tau is not None:  # the work of the command held over the last tick
            energy.add(q_all[k] - q_all[k - 1], tau, diag.tau_ref, G_prev,
                       diag.fallback_level > 0, DT)
        if due:
            st_c = st if exact_now else _measured_state(
                setup, sensor, st, f, tau, (k - last_cmd_tick) * DT, k * DT)
            tau, diag = ctrl.step(st_c)
            last_cmd_tick = k
            cmds.record(diag, t0, energy, period_s)
        G_prev = st.G
        S = 0.5 * float(st.dq @ st.H @ st.dq) + lam1 * ds.potential(st.x)
        was_passive = pas.add(S, st.x, energy)
        mi = manipulability(st.J)
        min_mi = min(min_mi, mi)
        passive = False
        if not final:
            assert tau is not None
            passive = bool(diag.passive)
            n_passive += passive
            tau_all[k], level_all[k] = tau, diag.fallback_level
        pas.remember(S, st.x, f, passive)
        if k % log_every == 0 or final:
            log.add(k * DT, st, None if final else tau, f, mi, S,
                    pas.balance if was_passive else np.nan, passive, diag, due)
        if not final:
            assert tau is not None
            sim.step(tau, f)
    return StepRecord(q_all, dq_all, tau_all, level_all, f_all, tau_hold, log.arrays(),
                      cmds.min_h, cmds.fallback_steps, cmds.step_us, cmds.qp_us,
                      float(min_mi), float(pas.min_balance), n_passive, st.x, energy.metrics(),
                      np.asarray(cmds.levels, dtype=int))


def step_checks(setup: RunSetup, rec: StepRecord, log_every: int = 10) -> dict[str, Any]:
    """Phase 3 of :func:`simulate`: exact geometry and the arm's limits on EVERY recorded
    control step; adds the decimated columns (``self_distance``, ``joint_margin``,
    ``obstacle_clearance``, ``max_speed_ratio``, ``max_torque_rate_Nm_s``) to ``rec.log``.

    Returns the arrays ``self_distance`` (N + 1,) m, ``obstacle_clearance`` (N + 1, K, B) m,
    ``joint_margins`` (N + 1, n) rad, and ``limits``: :func:`arm_limit_checks`'s metrics plus
    ``acceleration_reflex_steps_at_push_edges`` and ``settled``.
    """
    scenario, robot, log = setup.scenario, setup.robot, rec.log
    steps = rec.tau.shape[0]
    # exact geometry on every control step; the log keeps every log_every-th value
    idx = np.unique(np.r_[np.arange(0, steps + 1, log_every), steps])
    sd_all = setup.gt.self_distance(rec.q)
    clear_all = setup.gt.obstacle_clearance(rec.q, scenario.obstacles)  # (steps + 1, K, L)
    jm_all = setup.gt.joint_margins(rec.q)
    log["self_distance"] = sd_all[idx]
    log["joint_margin"] = jm_all[idx].min(axis=1)
    lim = arm_limit_checks(rec.q, rec.dq, rec.tau, rec.tau_hold, setup.limits,
                           np.asarray(robot.lower, float), np.asarray(robot.upper, float), DT)
    # per-log-sample maxima over the control steps since the previous sample
    for key in ("speed_ratio", "torque_rate_Nm_s"):
        per_step = lim.pop(f"_{key}")
        log[f"max_{key}"] = np.maximum.reduceat(per_step, np.r_[0, idx[:-1] + 1])
    # acceleration excesses into step k that follow a change of the external force within
    # PUSH_EDGE_WINDOW_S (steps k − w … k − 1 applied the new force)
    lim["acceleration_reflex_steps_at_push_edges"] = int(
        after_force_change(rec.f, max(1, round(PUSH_EDGE_WINDOW_S / DT)))
        [lim.pop("_acceleration_excess")].sum())
    win = max(1, round(SETTLED_WINDOW_S / DT))
    lim["settled"] = bool(np.all(np.linalg.norm(rec.dq[-win:], axis=1) < SETTLED_SPEED))
    if scenario.obstacles:
        log["obstacle_clearance"] = clear_all[idx].min(axis=2)  # (B, K)
    # the workspace: every moving link's lowest mesh vertex over the floor (and the table box)
    floor_all = setup.gt.floor_clearance(rec.q, setup.profile.floor_z())  # (steps + 1, L)
    log["floor_clearance"] = floor_all[idx].min(axis=1)
    box = setup.profile.table_box()
    table_all = setup.gt.table_clearance(rec.q, box) if box is not None else None
    if table_all is not None:
        log["table_clearance"] = table_all[idx].min(axis=1)
    ee = setup.robot.fk(rec.q, [setup.robot.end_effector])[:, 0, :3, 3]
    error = np.linalg.norm(ee - np.asarray(scenario.x_star, dtype=float), axis=1)
    return {"self_distance": sd_all, "obstacle_clearance": clear_all, "joint_margins": jm_all,
            "floor_clearance": floor_all, "table_clearance": table_all,
            "settling": settling(rec.dq, error, DT), "limits": lim}


def _tail_start(ok: np.ndarray) -> int | None:
    """Index of the first step of the final run of True in ``ok`` (None: its last entry is
    False)."""
    if not ok.size or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(bad[-1]) + 1 if bad.size else 0


def settling(dq: np.ndarray, error: np.ndarray, dt: float = DT) -> dict[str, Any]:
    """How a run ended, from its state at every control step: ``dq`` (N + 1, n) rad/s and the
    end effector's distance to x*, ``error`` (N + 1,) m.

    Returns ``settled`` (‖q̇‖ < :data:`SETTLED_SPEED` on every step of the last
    :data:`SETTLED_WINDOW_S`), ``settle_time_s`` (when the final stretch of ‖q̇‖ <
    :data:`SETTLED_SPEED` began, if it lasts ≥ the window; else None), ``reached_target``
    (settled with ‖x − x*‖ ≤ :data:`REACHED_TOLERANCE_M` at the end), ``reach_time_s`` (when
    the final stretch within that tolerance began; None if the run ends outside it),
    ``constrained_equilibrium`` (settled short of x*: held at rest by a constraint) and
    ``reached_tolerance_m``."""
    win = max(1, round(SETTLED_WINDOW_S / dt))
    slow = np.linalg.norm(dq, axis=1) < SETTLED_SPEED
    k_slow = _tail_start(slow)
    settled = k_slow is not None and slow.size - k_slow >= win
    k_near = _tail_start(error <= REACHED_TOLERANCE_M)
    reached = bool(settled and k_near is not None)
    return {
        "settled": bool(settled),
        "settle_time_s": k_slow * dt if settled and k_slow is not None else None,
        "reached_target": reached,
        "reach_time_s": k_near * dt if k_near is not None else None,
        "constrained_equilibrium": bool(settled and not reached),
        "reached_tolerance_m": REACHED_TOLERANCE_M,
    }


def run_metrics(setup: RunSetup, rec: StepRecord, checks: dict[str, Any],
                log_every: int = 10) -> dict[str, Any]:
    """Phase 4 of :func:`simulate`: the ``metrics.json`` content (keys listed there): what was
    run (:func:`_run_description`), what the truth measured (:func:`_truth_summary`), what the
    controller did (:func:`_controller_summary`), how it ended, the workspace and the spheres,
    and the hard-row violations (:func:`hard_violation_steps`)."""
    metrics = {**_run_description(setup, rec, log_every), **_truth_summary(setup, rec, checks),
               **_controller_summary(setup, rec)}
    metrics.update({k: v for k, v in (checks.get("settling") or {}).items() if k != "settled"})
    if setup.spec is not None and setup.spec.constraints:
        metrics["added_constraints"] = [c.to_dict() for c in setup.spec.constraints]
    metrics.update(_workspace_metrics(setup, checks))
    if setup.scenario.obstacles:
        metrics.update(_sphere_metrics(setup, checks["obstacle_clearance"]))
    hv = hard_violation_steps(metrics)
    metrics["hard_violation_steps"] = hv
    metrics["hard_violation_free"] = all(v == 0 for v in hv.values())
    return metrics


def _run_description(setup: RunSetup, rec: StepRecord, log_every: int) -> dict[str, Any]:
    """What was run: scenario, robot, constraints, plant and its variant, models, rates."""
    scenario = setup.scenario
    return {
        "scenario": scenario.name,
        "robot": setup.profile.name,
        "constrained": scenario.constrained,
        "constraints": sorted(setup.spec.constraint_names() if setup.spec is not None
                              else scenario.constraints),
        "plant": setup.sim.name,
        "model_dir": None if setup.model_dir is None else str(setup.model_dir),
        "model_files": dict(setup.model_files),
        "sca_form": setup.sca_form if setup.sca is not None else None,
        "evaluator": setup.evaluator,
        "steps": rec.tau.shape[0],
        "control_steps": len(rec.step_us),
        "duration_s": scenario.duration_s,
        "control_rate_hz": 1.0 / (setup.variant.period_ticks * DT),
        "plant_tick_s": DT,
        "plant_variant": setup.variant.to_dict(),
        "torque_estimate": (("known push + observer" if setup.external_torque_estimate
                             else "observer") if setup.observer is not None else
                            "known push" if setup.external_torque_estimate else "none"),
        "observer_gain_per_s": None if setup.observer is None else setup.observer.gain,
        "log_period_s": log_every * DT,
    }


def _truth_summary(setup: RunSetup, rec: StepRecord, checks: dict[str, Any]) -> dict[str, Any]:
    """What the truth measured on every tick: the final error, self distance, sphere
    penetration (the clearances themselves: :func:`_sphere_metrics`), joint margins, the
    manipulability, the barriers' minima, the fallbacks per command, the arm's limits
    (:func:`arm_limit_checks`) and whether the run settled."""
    scenario, x = setup.scenario, rec.x
    steps = rec.tau.shape[0]
    sd_all, clear_all, jm_all = (checks["self_distance"], checks["obstacle_clearance"],
                                 checks["joint_margins"])
    lim = dict(checks["limits"])
    settled = lim.pop("settled")
    # per command (a held command is one decision however many plant ticks it lasts)
    cmd = rec.level if rec.command_level is None else rec.command_level
    levels, counts = np.unique(cmd[cmd > 0], return_counts=True)
    return {
        "x_star_m": list(scenario.x_star),
        "final_position_m": x.tolist(),
        "final_position_error_m": float(np.linalg.norm(x - np.asarray(scenario.x_star))),
        "true_min_self_distance_m": float(sd_all.min()),  # minima over every 1-ms step
        "true_self_collision_steps": int((sd_all < 0).sum()),
        "true_sphere_penetration_steps": int((clear_all.reshape(steps + 1, -1) < 0).any(axis=1)
                                             .sum()) if scenario.obstacles else 0,
        "true_min_obstacle_clearance_m": None,
        "true_min_obstacle_centre_distance_m": None,
        "true_min_obstacle_clearance_per_link_m": {},
        "min_joint_limit_margin_rad": float(jm_all.min()),
        "joint_limit_violations": int((jm_all < 0).any(axis=1).sum()),
        "min_manipulability": float(rec.min_mi),
        "final_manipulability": float(rec.log["mi"][-1]),
        "min_h": {n_: (float(v) if np.isfinite(v) else None) for n_, v in rec.min_h.items()},
        "qp_fallback_steps": rec.fallback_steps,
        "fallback_steps_by_level": {str(int(lv)): int(c) for lv, c in
                                    zip(levels, counts, strict=True)},
        **lim,
        "settled": settled,
        "final_joint_speed_rad_s": float(np.linalg.norm(rec.dq[-1])),
    }


def _controller_summary(setup: RunSetup, rec: StepRecord) -> dict[str, Any]:
    """What the controller was and did: its limits, objective, passivity, energy, step times,
    solver, damping and every constraint's ε."""
    scenario, cfg = setup.scenario, setup.cfg
    steps = rec.tau.shape[0]
    return {
        "arm_limits": setup.limits.to_dict(),
        "arm_limits_in_controller": setup.arm_limits_in_controller,
        "qp_objective": cfg.objective,
        "passive_fraction": rec.n_passive / max(steps, 1),
        "passivity_min_balance_J": (float(rec.min_balance) if np.isfinite(rec.min_balance)
                                    else None),
        **rec.energy,
        "max_external_force_N": float(max((np.linalg.norm(v) for v in rec.log["f_ext"]),
                                          default=0.0)),
        "control_step_median_us": float(np.median(rec.step_us)) if rec.step_us else None,
        "control_step_p99_us": (float(np.percentile(rec.step_us, 99)) if rec.step_us
                                else None),
        "qp_step_median_us": float(np.median(rec.qp_us)) if rec.qp_us else None,
        "solver": setup.ctrl.solver_name,
        "external_torque_estimate": setup.external_torque_estimate,
        "damping_Ns_per_m": list(cfg.damping),
        "max_speed_m_s": scenario.max_speed,
        "eps": effective_eps(setup.spec, cfg) if setup.spec is not None else None,
        "eps_external_collision": setup.eca_margin,
        "obstacles": [{"centre_m": list(c), "radius_m": r} for c, r in scenario.obstacles],
    }


def _workspace_metrics(setup: RunSetup, checks: dict[str, Any]) -> dict[str, Any]:
    """The floor (every moving link's lowest mesh point, every tick) and the table box."""
    floor_all, table_all = checks.get("floor_clearance"), checks.get("table_clearance")
    out: dict[str, Any] = {}
    if floor_all is not None:
        out.update({
            "floor_z_m": setup.profile.floor_z(),
            "true_min_floor_clearance_m": float(floor_all.min()) if floor_all.size else None,
            "true_floor_penetration_steps": int((floor_all < 0).any(axis=1).sum()),
            "true_min_floor_clearance_per_link_m": {
                ln: float(floor_all[:, i].min()) for i, ln in enumerate(setup.gt.floor_links)},
        })
    box = setup.profile.table_box()
    out["table_box_m"] = None if box is None else [list(box[0]), list(box[1])]
    if table_all is not None:
        out["true_min_table_clearance_m"] = float(table_all.min())
        out["true_table_penetration_steps"] = int((table_all < 0).any(axis=1).sum())
    return out


def _sphere_metrics(setup: RunSetup, clear_all: np.ndarray) -> dict[str, Any]:
    """Surface clearance to the spheres (min over ticks, bodies and spheres; per body) and the
    distance to their centres, from the (N + 1, K, B) clearances."""
    radius = np.array([r for _, r in setup.scenario.obstacles])
    return {
        "true_min_obstacle_clearance_m": float(clear_all.min()),
        "true_min_obstacle_centre_distance_m": float((clear_all + radius[None, :, None]).min()),
        "true_min_obstacle_clearance_per_link_m": {
            b: float(clear_all[:, :, i].min()) for i, b in enumerate(setup.gt.body_names)},
    }


def sphere_clearance_warning(metrics: dict[str, Any]) -> str | None:
    """One line when a run with C3 had a link inside a sphere (exact geometry: the true
    clearance went negative), saying what to change; None otherwise."""
    clr = metrics.get("true_min_obstacle_clearance_m")
    if (clr is None or clr >= 0 or not metrics.get("constrained")
            or "external_collision" not in (metrics.get("constraints") or ())):
        return None
    per_link: dict[str, float] = metrics.get("true_min_obstacle_clearance_per_link_m") or {}
    worst = min(per_link, key=lambda k: per_link[k]) if per_link else "a link"
    eps = float((metrics.get("eps") or {}).get("external_collision", float("nan")))
    info = metrics.get("eps_external_collision") or {}
    f = (metrics.get("model_files") or {}).get("jsdf", "the JSDF model")
    msg = (f"{worst} went {100 * -clr:.1f} cm inside a sphere (true clearance {clr:.4f} m, "
           f"exact geometry) on {metrics.get('true_sphere_penetration_steps')} of "
           f"{metrics.get('steps')} steps despite C3 (ε_ECA = {eps:.3g} m)")
    if info.get("certified_model_margin_m") is None:
        msg += (f"; the JSDF model {f} carries no certified margin: run `boundary-learn certify "
                f"{f} --write` (or --out FILE) so that C3 allows for its error")
    elif not info.get("band_covers_sphere_radii"):
        band = info.get("certified_band_m") or [0.0, 0.0]
        msg += (f"; its certified margin covers spheres of radius {band[0]:g}–{band[1]:g} m "
                "only: certify it again with a --band that reaches the sphere radius")
    elif not info.get("certified_margin_added"):
        msg += "; the model's certified margin was not used (an explicit controller config)"
    else:
        msg += ("; C3 is soft and the QP relaxed it (see min_h): raise the clearance ε_ECA "
                "or the slack weight")
    return msg


def simulate(run: RunSpec | Scenario, /, **options: Any) -> SimulationResult:
    """Simulate a run and measure it.

    Args:
        run: a :class:`~boundary_learn.simulation.spec.RunSpec` (the scenario, the robot's
            profile, model files, plant variant, controller config and constraints; its
            docstring documents every field), or a
            :class:`~boundary_learn.simulation.scenarios.Scenario` (from
            :func:`~boundary_learn.simulation.scenarios.get_scenario`;
            ``scenario.without_constraints()`` for the comparison run) with the spec's fields
            as keywords (``simulate(scenario, plant="pinocchio")``).
        options: RunSpec fields that replace ``run``'s.

    Metrics (units in the key names): robot, steps, duration_s, final_position_error_m,
    true_min_self_distance_m, true_min_obstacle_clearance_m (surface clearance, min over bodies
    and obstacles; None without obstacles), true_min_obstacle_centre_distance_m, per_link
    clearance, obstacles, min_joint_limit_margin_rad, min_manipulability, min_h (per constraint,
    over all control steps), qp_fallback_steps, fallback_steps_by_level ({"1": n, "2": n}),
    passivity_min_balance_J, passive_fraction, control_step_median_us (Pinocchio state + QP
    step), qp_step_median_us; checked on every control step (not only the log):
    true_self_collision_steps, true_sphere_penetration_steps, joint_limit_violations (steps),
    and the real-arm limits of :func:`arm_limit_checks` (max_joint_speed_ratio,
    max_joint_acceleration_ratio, max_torque_ratio, max_torque_rate_Nm_s, max_torque_rate_ratio,
    reflex_steps, reflex_steps_by_kind, acceleration_reflex_steps_at_push_edges: the
    acceleration ones within ``PUSH_EDGE_WINDOW_S`` after the external force changed);
    settled (‖q̇‖ < 0.05 rad/s on every step of the last second), split by :func:`settling` into
    reached_target / constrained_equilibrium (with settle_time_s, reach_time_s); the floor,
    on every step from the link meshes (:meth:`GroundTruth.floor_clearance`): floor_z_m,
    true_min_floor_clearance_m, true_floor_penetration_steps,
    true_min_floor_clearance_per_link_m (and, with the profile's table box, table_box_m,
    true_min_table_clearance_m, true_table_penetration_steps); hard_violation_steps (per hard
    row family, :func:`hard_violation_steps`) and hard_violation_free; final_joint_speed_rad_s,
    arm_limits (the limits used), model_files, eps (every constraint's ε) and
    eps_external_collision (C3's ε: clearance + the JSDF's certified margin, see
    :func:`eca_margin_info`). :func:`sphere_clearance_warning` gives the one-line warning for a
    run whose true sphere clearance went negative.
    """
    spec = run_spec(run, **options).resolved()
    setup = build_run(spec)
    rec = run_steps(setup, spec.log_every)
    checks = step_checks(setup, rec, spec.log_every)
    return SimulationResult(setup.scenario, run_metrics(setup, rec, checks, spec.log_every),
                            rec.log)

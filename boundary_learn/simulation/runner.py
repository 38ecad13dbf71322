"""Run one scenario: MuJoCo (or Pinocchio) plant, the R-CBF-QP at 1 kHz on the Pinocchio model,
external forces from the schedule, exact-geometry ground truth, metrics.

Passivity balance (paper remark 1, DESIGN.md): with storage S = ½q̇ᵀHq̇ + λ₁P(x) (J; λ₁ the damping
eigenvalue along f, P the DS potential), the nominal law gives Ṡ ≤ Fₑₓₜᵀẋ. Over each maximal run
of consecutive steps whose torque equals the passive law's (no constraint active, no fallback,
no saturation) we accumulate  Σ Fₑₓₜ,ₖᵀ(xₖ₊₁ − xₖ) − (S(end) − S(start))  (exact work of the
piecewise-constant force) and report its minimum over all runs and times.

What a real arm would refuse (checked on EVERY 1-ms control step, not only the decimated log),
against :meth:`boundary_learn.robot.limits.ArmLimits.for_robot` (the Franka's published table,
else the URDF's ``velocity``/``effort``):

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
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.simulation.ds import SaturatedLinearDS
from boundary_learn.simulation.ground_truth import GroundTruth
from boundary_learn.simulation.models import DEFAULT_MODEL_DIR, load_models
from boundary_learn.simulation.plant import make_plant
from boundary_learn.simulation.scenarios import CONSTRAINTS, Scenario

__all__ = ["SimulationResult", "arm_limit_checks", "initial_configuration", "simulate"]

DT = 1e-3  #: control period (s): 1 kHz

#: ‖q̇‖ (rad/s) below which the arm counts as settled (over the whole last second of a run)
SETTLED_SPEED = 0.05
SETTLED_WINDOW_S = 1.0
_LIMIT_RTOL = 1e-9  #: relative tolerance of the per-step limit checks (round-off)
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
            since the previous log sample).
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


def simulate(
    scenario: Scenario,
    *,
    model_dir: str | Path = DEFAULT_MODEL_DIR,
    plant: str = "mujoco",
    log_every: int = 10,
    config: Any = None,
    robot: Any = None,
    external_torque_estimate: bool = True,
    sca_form: str = "classification",
    ground_truth: GroundTruth | None = None,
    arm_limits: bool = True,
) -> SimulationResult:
    """Simulate ``scenario`` and measure it.

    Args:
        scenario: what to run (use ``scenario.without_constraints()`` for the comparison run).
        model_dir: folder with ``panda_sca.npz`` / ``panda_jsdf.npz`` (only the needed ones).
        plant: ``"mujoco"`` or ``"pinocchio"``.
        log_every: log (and check ground truth) every this many control steps (10 → 10 ms).
        config: a :class:`~boundary_learn.control.ControllerConfig` (default: the package's,
            with ε_SA = ``scenario.sa_floor``).
        external_torque_estimate: give the controller τ_ext = JᵀF_ext (what a Panda's external
            torque estimate provides) for its ECBF rows; False: the controller assumes τ_ext = 0.
        sca_form: ``"classification"`` (paper) or ``"distance"`` SCA model file.
        robot, ground_truth: reuse already built objects (speed).
        arm_limits: give the controller the arm's joint-velocity and torque-rate limits
            (:class:`~boundary_learn.robot.limits.ArmLimits`) as QP constraints; False: only
            joint positions and torques (the controller before issue 11, for comparisons).
            The plant checks every limit either way.

    Metrics (units in the key names): steps, duration_s, final_position_error_m,
    true_min_self_distance_m, true_min_obstacle_clearance_m (surface clearance, min over bodies
    and obstacles; None without obstacles), true_min_obstacle_centre_distance_m, per_link
    clearance, min_joint_limit_margin_rad, min_manipulability, min_h (per constraint, over all
    control steps), qp_fallback_steps, fallback_steps_by_level ({"1": n, "2": n}),
    passivity_min_balance_J, passive_fraction, control_step_median_us (Pinocchio state + QP
    step), qp_step_median_us; checked on every control step (not only the log):
    true_self_collision_steps, true_sphere_penetration_steps, joint_limit_violations (steps),
    and the real-arm limits of :func:`arm_limit_checks` (max_joint_speed_ratio,
    max_joint_acceleration_ratio, max_torque_ratio, max_torque_rate_Nm_s, max_torque_rate_ratio,
    reflex_steps, reflex_steps_by_kind, acceleration_reflex_steps_at_push_edges: the
    acceleration ones within ``PUSH_EDGE_WINDOW_S`` after the external force changed);
    settled (‖q̇‖ < 0.05 rad/s on every step of the last second), final_joint_speed_rad_s,
    arm_limits (the limits used).
    """
    import dataclasses

    from boundary_learn.control import (
        ControllerConfig,
        PinocchioDynamics,
        TorqueLimits,
        build_controller,
        manipulability,
    )
    from boundary_learn.robot import RobotModel
    from boundary_learn.robot.limits import ArmLimits

    robot = robot or RobotModel.from_preset("panda")
    limits = ArmLimits.for_robot(robot)
    gt = ground_truth or GroundTruth(robot)
    cons = scenario.constraints
    unknown = set(cons) - set(CONSTRAINTS)
    if unknown:
        from boundary_learn.errors import ConfigError

        raise ConfigError(f"unknown constraints {sorted(unknown)}")
    sca, jsdf = load_models(model_dir, robot, sca="self_collision" in cons,
                            jsdf="external_collision" in cons, sca_form=sca_form)
    cfg = config or ControllerConfig()
    cfg = dataclasses.replace(cfg, eps_sa=scenario.sa_floor, dt=DT)
    if config is None:
        cfg = dataclasses.replace(cfg, damping=(scenario.damping,) * 3)
    if sca is not None and config is None:
        # the model's zero-false-negative margin: Γ > margin ⇒ free on its test set
        # (for the distance form, in metres)
        cfg = dataclasses.replace(cfg, eps_sca=max(float(getattr(sca, "margin", 0.0)), 0.0))
    dyn = PinocchioDynamics.from_robot(robot)
    lower = np.asarray(robot.lower, dtype=float)
    upper = np.asarray(robot.upper, dtype=float)
    ds = SaturatedLinearDS(list(scenario.x_star), scenario.ds_gain, scenario.max_speed)
    obstacles = [(np.asarray(c, dtype=float), float(r)) for c, r in scenario.obstacles]
    ctrl = build_controller(
        ds,
        lower=lower,
        upper=upper,
        torque_limits=TorqueLimits(-np.asarray(limits.torque, dtype=float),
                                   np.asarray(limits.torque, dtype=float)),
        velocity_limits=limits.velocity if arm_limits else None,
        torque_rate_limits=limits.torque_rate if arm_limits else None,
        acceleration_limits=limits.acceleration if arm_limits else None,
        config=cfg,
        joint_names=list(robot.joint_names),
        sca=sca,
        jsdf=jsdf,
        obstacles=obstacles if jsdf is not None else (),
        eca_links=scenario.eca_links,
        singularity="singularity" in cons,
        joint_limits="joint_limits" in cons,
    )
    sim = make_plant(plant, robot, scenario.obstacles, dt=DT)
    q0 = initial_configuration(scenario, dyn, lower, upper)
    sim.reset(q0)
    lam1 = float(cfg.damping[0])

    steps = round(scenario.duration_s / DT)
    n_j = len(q0)
    # every control step's state and command, for the per-step limit and geometry checks
    q_all = np.empty((steps + 1, n_j))
    dq_all = np.empty((steps + 1, n_j))
    tau_all = np.empty((steps, n_j))
    level_all = np.zeros(steps, dtype=int)
    names = [b.name for b in ctrl.barriers]
    min_h = {n: np.inf for n in names}
    f_all = np.zeros((steps + 1, 3))
    logs: dict[str, list[Any]] = {k: [] for k in (
        "t", "q", "dq", "x", "tau", "f_ext", "mi", "storage", "balance", "passive", "fallback")}
    hlogs: dict[str, list[float]] = {n: [] for n in names}
    fallback_steps = 0
    step_us: list[float] = []
    qp_us: list[float] = []
    min_mi = np.inf
    balance = 0.0
    min_balance = np.inf
    prev: tuple[float, np.ndarray, np.ndarray, bool] | None = None  # S, x, F, passive
    n_passive = 0
    x = np.zeros(3)
    for k in range(steps + 1):
        t = k * DT
        t0 = time.perf_counter()
        f = scenario.forces.at(t)
        f_all[k] = f
        q_now, dq_now = sim.q, sim.dq
        tau_ext = None
        if external_torque_estimate and np.any(f):
            tau_ext = dyn.frame_jacobian(q_now)[:3].T @ f
        st = dyn.compute(q_now, dq_now, tau_ext=tau_ext, t=t)
        final = k == steps
        q_all[k] = st.q
        dq_all[k] = st.dq
        if k == 0:
            tau_hold = st.G.copy()  # the arm holds gravity before the first command
        if not final:
            tau, diag = ctrl.step(st)
        t1 = time.perf_counter()
        x = st.x
        S = 0.5 * float(st.dq @ st.H @ st.dq) + lam1 * ds.potential(x)
        was_passive = False
        if prev is not None:
            S0, x0_, F0, was_passive = prev
            if was_passive:
                balance += float(F0 @ (x - x0_)) - (S - S0)
                min_balance = min(min_balance, balance)
            else:
                balance = 0.0
        mi = manipulability(st.J)
        min_mi = min(min_mi, mi)
        if final:
            passive = False
        else:
            step_us.append((t1 - t0) * 1e6)
            qp_us.append(diag.step_time_s * 1e6)
            passive = bool(diag.passive)
            n_passive += passive
            tau_all[k] = tau
            level_all[k] = diag.fallback_level
            if diag.fallback_level > 0:
                fallback_steps += 1
            for n_, hv in diag.h.items():
                if hv.size:
                    min_h[n_] = min(min_h[n_], float(np.min(hv)))
        prev = (S, x.copy(), f, passive)
        if k % log_every == 0 or final:
            logs["t"].append(t)
            logs["q"].append(st.q.copy())
            logs["dq"].append(st.dq.copy())
            logs["x"].append(x.copy())
            logs["tau"].append(tau.copy() if not final else np.full(st.n, np.nan))
            logs["f_ext"].append(f)
            logs["mi"].append(mi)
            logs["storage"].append(S)
            logs["balance"].append(balance if was_passive else np.nan)
            logs["passive"].append(passive)
            logs["fallback"].append(diag.fallback_level if not final else 0)
            for n_ in names:
                hl = diag.h.get(n_) if not final else None
                hlogs[n_].append(float(np.min(hl)) if hl is not None and hl.size else np.nan)
        if not final:
            sim.step(tau, f)

    log = {k: np.asarray(v) for k, v in logs.items()}
    for n_, v in hlogs.items():
        log[f"h_{n_}"] = np.asarray(v)
    # exact geometry on every control step; the log keeps every log_every-th value
    idx = np.unique(np.r_[np.arange(0, steps + 1, log_every), steps])
    sd_all = gt.self_distance(q_all)
    clear_all = gt.obstacle_clearance(q_all, scenario.obstacles)  # (steps + 1, K, L)
    jm_all = gt.joint_margins(q_all)
    sd, clear, jm = sd_all[idx], clear_all[idx], jm_all[idx]
    log["self_distance"] = sd
    log["joint_margin"] = jm.min(axis=1)
    lim = arm_limit_checks(q_all, dq_all, tau_all, tau_hold, limits,
                           np.asarray(robot.lower, float), np.asarray(robot.upper, float), DT)
    # per-log-sample maxima over the control steps since the previous sample
    for key in ("speed_ratio", "torque_rate_Nm_s"):
        per_step = lim.pop(f"_{key}")
        log[f"max_{key}"] = np.maximum.reduceat(per_step, np.r_[0, idx[:-1] + 1])
    # acceleration excesses into step k that follow a change of the external force within
    # PUSH_EDGE_WINDOW_S (steps k − w … k − 1 applied the new force)
    lim["acceleration_reflex_steps_at_push_edges"] = int(
        after_force_change(f_all, max(1, round(PUSH_EDGE_WINDOW_S / DT)))
        [lim.pop("_acceleration_excess")].sum())
    win = max(1, round(SETTLED_WINDOW_S / DT))
    settled = bool(np.all(np.linalg.norm(dq_all[-win:], axis=1) < SETTLED_SPEED))
    levels, counts = np.unique(level_all[level_all > 0], return_counts=True)
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "constrained": scenario.constrained,
        "constraints": sorted(cons),
        "plant": sim.name,
        "model_dir": str(model_dir),
        "sca_form": sca_form if sca is not None else None,
        "steps": steps,
        "duration_s": scenario.duration_s,
        "control_rate_hz": 1.0 / DT,
        "log_period_s": log_every * DT,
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
        "min_manipulability": float(min_mi),
        "final_manipulability": float(log["mi"][-1]),
        "min_h": {n_: (float(v) if np.isfinite(v) else None) for n_, v in min_h.items()},
        "qp_fallback_steps": fallback_steps,
        "fallback_steps_by_level": {str(int(lv)): int(c) for lv, c in
                                    zip(levels, counts, strict=True)},
        **lim,
        "settled": settled,
        "final_joint_speed_rad_s": float(np.linalg.norm(dq_all[-1])),
        "arm_limits": limits.to_dict(),
        "arm_limits_in_controller": arm_limits,
        "qp_objective": cfg.objective,
        "passive_fraction": n_passive / max(steps, 1),
        "passivity_min_balance_J": float(min_balance) if np.isfinite(min_balance) else None,
        "max_external_force_N": float(max((np.linalg.norm(v) for v in log["f_ext"]),
                                          default=0.0)),
        "control_step_median_us": float(np.median(step_us)) if step_us else None,
        "qp_step_median_us": float(np.median(qp_us)) if qp_us else None,
        "solver": ctrl.solver_name,
        "external_torque_estimate": external_torque_estimate,
        "damping_Ns_per_m": list(cfg.damping),
        "max_speed_m_s": scenario.max_speed,
        "eps": {"joint_limits": cfg.eps_jl, "self_collision": cfg.eps_sca,
                "external_collision": cfg.eps_eca, "singularity": cfg.eps_sa},
    }
    if scenario.obstacles:
        log["obstacle_clearance"] = clear.min(axis=2)  # (B, K)
        metrics["true_min_obstacle_clearance_m"] = float(clear_all.min())
        radius = np.array([r for _, r in scenario.obstacles])
        metrics["true_min_obstacle_centre_distance_m"] = float(
            (clear_all + radius[None, :, None]).min())
        metrics["true_min_obstacle_clearance_per_link_m"] = {
            b: float(clear_all[:, :, i].min()) for i, b in enumerate(gt.body_names)}
    return SimulationResult(scenario, metrics, log)

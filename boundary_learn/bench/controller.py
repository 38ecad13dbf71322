"""``bench controller``: one full R-CBF-QP control step, ours vs the same QP in CVXPY.

Scenario (any robot profile, default the Panda; 1 kHz, Pinocchio ABA as the plant): from the
profile's home pose the DS f = −5(x − x*) drives the end effector past a sphere obstacle
(r = 5 cm), so constraints switch between active and inactive along the run. x* and the obstacle
centre are placed relative to the end effector at home, x_h: x* = x_h + (0.093, −0.3, −0.087) m,
c = x_h + (0.143, −0.15, −0.037) m (on the Panda, x_h = [0.307, 0, 0.487] m: x* ≈ [0.4, −0.3,
0.4], c ≈ [0.45, −0.15, 0.45]). The controller is :func:`~boundary_learn.control.controller_for`
of the profile, so all of C1–C4 are in the QP at every step: joint limits; self-collision (SCA
value, gradient and curvature); external collision for every JSDF link and the obstacle;
manipulability (closed-form gradient, exact curvature); and the limits of the real arm from
``profile.arm_limits()`` — joint-velocity CBF rows (hard), joint-acceleration rows (soft, where
the profile knows them) and the torque box intersected with the torque-rate box around the last
command. The
objective is the controller's default (Gauss: (τ − τ_ref)ᵀH⁻¹(τ − τ_ref)); the CVXPY baseline
solves the same QP (same objective via a Cholesky factor of its torque block, same rows, same
box for the recorded step).

The SCA and JSDF evaluators are trained model files named by the profile. The headline numbers
use the models the campaign and ``simulate`` load by default (``[models] sca``, ``jsdf``;
Panda: ``models/panda_sca.npz`` 7-256-256-128-64, the most accurate SCA, and
``models/panda_jsdf.npz``, 9 × 3-64-64-64-1) and the campaign's constraint set (the above plus
the workspace ``floor`` rows under every link; ``floor=False`` leaves them out) — so the
headline is the controller the campaign measures. The same run also times the loop with the
smaller *control* models (``sca_control``, ``jsdf_control``; Panda:
``panda_sca_paper_arch.npz``, the paper's 7-80-50-30-10 Tanh SCA net, and
``panda_jsdf_compact.npz``, 9 links × 3-32-32-32-1), without the floor rows, and with full
Hessians instead of the directional curvature
(:func:`~boundary_learn.control.directional_from_hessian`), so the cost of model size, of the
floor and of the Hessian is measured, not assumed (``variants``). When a file is missing, does
not load or was made for another robot, the analytic stand-ins of
:mod:`boundary_learn.control.analytic` are used (a random Tanh MLP, spheres on the profile's
``sphere_links``) and the result says so (``evaluators``).

Every timing reports the median, the 99th percentile and the maximum over the timed steps
(``step_median_us``, ``step_p99_us``, ``step_max_us``): a 1-kHz loop lives with its tail, not
its median.

Curvature: an ECBF needs q̇ᵀ∇²h q̇ only. The exported evaluators compute it exactly by second-order
forward mode (``evaluate_directional``: the same number as q̇ᵀ(∇²h)q̇ from the full Hessian, checked
in the tests), which is what the controller uses; the ``hessian`` variant forces the full n×n
Hessians (SCA and all 9 JSDF links) for comparison.

Timed, per control step (``time.perf_counter_ns``, garbage collector paused during the loops):

* ``ours`` — state in (q, q̇) → τ out: :meth:`PinocchioDynamics.compute` + :meth:`RCBFQP.step`
  (DAQP back-end, warm-started), including diagnostics;
* ``cvxpy_rebuild`` — the same state and the same constraint evaluation (:meth:`RCBFQP.assemble`),
  then the same QP formulated in CVXPY and solved, every step — what the paper's simulation did
  (the authors' reference code builds ``cp.Variable``/``cp.Problem`` inside its control loop).
  ``ratios.step_vs_cvxpy`` is against this path;
* ``cvxpy`` — as above but the CVXPY problem is written once with ``cp.Parameter`` s (DPP: compiled
  once) and only re-solved — the fastest way to use CVXPY; ``ratios.step_vs_cvxpy_parametrized``.

Ours runs first, in closed loop (the plant step is outside the timed region); the first
``cvxpy_iterations`` states of that run are then replayed through the CVXPY paths, and CVXPY's τ is
compared with ours (``max_abs_tau_diff_Nm``). ``step_median_cpu_us`` is the same step in thread CPU
time (excludes time the process was descheduled by other jobs). Times drift 10–40 % on a loaded
machine; ratios are from the same run. While timing, the process is pinned to one CPU
(``pinned_cpu``; Linux), so "one core" holds for numpy's BLAS threads too.
"""

from __future__ import annotations

import gc
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.control import (
    ControllerConfig,
    LinearDS,
    PinocchioDynamics,
    QPProblem,
    SphereJSDF,
    TanhMLPSCA,
    controller_for,
    directional_from_hessian,
)
from boundary_learn.robot.profile import RobotProfile

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel

__all__ = ["run"]

#: x* and the obstacle centre relative to the end effector at the home pose (m), and its radius.
X_STAR_OFFSET = np.array([0.093, -0.3, -0.087])
OBSTACLE_OFFSET = np.array([0.143, -0.15, -0.037])
OBSTACLE_RADIUS = 0.05
TARGET_MEDIAN_US = 300.0
TARGET_P99_US = 1000.0  #: a 1-kHz loop must finish its steps inside the period
TARGET_RATIO = 20.0


def _load_evaluators(
    profile: RobotProfile, robot: RobotModel, dyn: PinocchioDynamics, home: np.ndarray,
    sca_path: Path | None, jsdf_path: Path | None, *, control: bool = False,
) -> tuple[Any, Any, dict[str, str]]:
    """Trained models when available (default: the profile's ``sca``/``jsdf`` models — the
    campaign's —, or with ``control`` its smaller ``sca_control``/``jsdf_control`` models, from
    the bundled models), else analytic stand-ins; plus a description of each. An explicit
    ``sca_path``/``jsdf_path`` must load: its error is raised (a benchmark of a stand-in the
    user did not ask for measures nothing)."""
    from boundary_learn import load_model
    from boundary_learn.errors import ConfigError

    desc: dict[str, str] = {}
    sca: Any = None
    jsdf: Any = None
    defaults = {k: profile.model_path(f"{k}_control" if control else k) for k in ("sca", "jsdf")}
    for kind, path in (("sca", sca_path), ("jsdf", jsdf_path)):
        p = path if path is not None else defaults[kind]
        model = None
        if path is not None:  # asked for: it must load and be of its kind (errors propagate)
            model = load_model(str(p), robot=robot)
            if getattr(model, "kind", kind) != kind:
                raise ConfigError(f"{p} holds a {model.kind!r} model, expected a {kind!r} one")
        elif p.exists():
            try:
                model = load_model(str(p), robot=robot)
            except Exception as e:  # a default that does not load: fall back, but say why
                desc[kind] = f"analytic stand-in ({p.name} did not load: {type(e).__name__})"
        else:
            desc[kind] = f"analytic stand-in ({p.name} not found)"
        if model is not None:
            desc[kind] = f"model file {p.name}"
            if kind == "sca":
                sca = model
            else:
                jsdf = model
    if sca is None:
        sca = TanhMLPSCA.random(dyn.joint_names, seed=0, value_at=home, value=1.0)
        desc["sca"] = (desc.get("sca", "analytic stand-in")
                       + f": random Tanh MLP {dyn.n}-80-50-30-10-2")
    if jsdf is None:
        jsdf = SphereJSDF.for_profile(profile, dyn.model, robot=robot, radii=0.08)
        desc["jsdf"] = (desc.get("jsdf", "analytic stand-in")
                        + f": one sphere per link ({len(jsdf.link_names)} links), Pinocchio FK")
    return sca, jsdf, desc


def _pairwise_sca(profile: RobotProfile, robot: RobotModel) -> tuple[Any, str] | None:
    """The profile's pairwise SCA model (``sca_pairwise``) when it has one that loads."""
    from boundary_learn import load_model

    if "sca_pairwise" not in profile.models:
        return None
    p = profile.find_model("sca_pairwise", None)
    if not p.is_file():
        return None
    return load_model(str(p), robot=robot), f"model file {p.name}"


class _CvxpyQP:
    """The level-0 R-CBF-QP in CVXPY with parameters (DPP), same objective and rows as ours."""

    def __init__(self, prob: QPProblem, cfg: ControllerConfig, solver: str) -> None:
        import cvxpy as cp

        self.cp = cp
        n, ms = prob.n, prob.n_soft  # ms slack variables relax the mr soft rows
        mh = prob.hard_rows.stop
        mr = prob.soft_rows.stop - prob.soft_rows.start
        self.n, self.ms, self.mh = n, ms, mh
        self.tau = cp.Variable(n)
        self.delta = cp.Variable(ms)
        # torque block of the objective (τ − τ_ref)ᵀQ(τ − τ_ref) = ‖W(τ − τ_ref)‖², Q = WᵀW
        self.W = cp.Parameter((n, n))
        self.W_ref = cp.Parameter(n)
        self.lb = cp.Parameter(n)
        self.ub = cp.Parameter(n)
        self.Ah = cp.Parameter((mh, n))
        self.bh = cp.Parameter(mh)
        self.As = cp.Parameter((mr, n))
        self.bs = cp.Parameter(mr)
        sw = np.sqrt(np.diag(prob.P)[n:] / 2.0)
        smap = prob.slack_map if prob.slack_map is not None else np.eye(mr)
        self.smap = smap
        obj = (
            cp.sum_squares(self.W @ self.tau - self.W_ref)
            + cp.sum_squares(cp.multiply(sw, self.delta))
        )
        cons = [
            self.Ah @ self.tau <= self.bh,
            self.As @ self.tau - smap @ self.delta <= self.bs,
            self.delta >= 0,
            self.tau >= self.lb,
            self.tau <= self.ub,
        ]
        self.problem = cp.Problem(cp.Minimize(obj), cons)
        if not self.problem.is_dpp():  # pragma: no cover
            raise RuntimeError("CVXPY baseline is not DPP")
        self.solver = solver
        self.sw = sw

    @staticmethod
    def _w(prob: QPProblem) -> np.ndarray:
        """W with WᵀW = Q_tau (upper Cholesky factor)."""
        return np.linalg.cholesky(prob.Q_tau).T

    def solve(self, prob: QPProblem, box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Solve with τ in ``box`` (this step's torque ∩ torque-rate box)."""
        n, mh = self.n, self.mh
        W = self._w(prob)
        self.W.value = W
        self.W_ref.value = W @ prob.command.tau_ref
        self.lb.value, self.ub.value = box
        self.Ah.value = prob.A[:mh, :n]
        self.bh.value = prob.b[:mh]
        self.As.value = prob.A[mh:, :n]
        self.bs.value = prob.b[mh:]
        self.problem.solve(solver=self.solver, warm_start=True)
        if self.tau.value is None:
            raise RuntimeError(f"CVXPY/{self.solver}: {self.problem.status}")
        return np.asarray(self.tau.value)

    def solve_rebuilt(self, prob: QPProblem, box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Build a fresh, parameter-free CVXPY problem for this state and solve it."""
        cp = self.cp
        n, mh = self.n, self.mh
        tau, delta = cp.Variable(n), cp.Variable(self.ms)
        W = self._w(prob)
        obj = (
            cp.sum_squares(W @ tau - W @ prob.command.tau_ref)
            + cp.sum_squares(cp.multiply(self.sw, delta))
        )
        cons = [
            prob.A[:mh, :n] @ tau <= prob.b[:mh],
            prob.A[mh:, :n] @ tau - self.smap @ delta <= prob.b[mh:],
            delta >= 0,
            tau >= box[0],
            tau <= box[1],
        ]
        p = cp.Problem(cp.Minimize(obj), cons)
        p.solve(solver=self.solver)
        if tau.value is None:
            raise RuntimeError(f"CVXPY/{self.solver}: {p.status}")
        return np.asarray(tau.value)


def _stats(ns: list[int]) -> dict[str, float]:
    """Median, 99th percentile, maximum and mean (µs) of step times given in ns."""
    a = np.asarray(ns, dtype=np.float64) / 1e3
    if a.size == 0:
        return {"median_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan"),
                "mean_us": float("nan"), "n": 0}
    return {
        "median_us": float(np.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a.max()),
        "mean_us": float(a.mean()),
        "n": int(a.size),
    }


def _no_level0_message(dyn: PinocchioDynamics, qp: Any, q0: np.ndarray, prof: Any,
                       iterations: int) -> str:
    """Why no timed step solved the QP at level 0: the hard rows already negative at the
    start pose, named (with the floor's hint when it is one of them)."""
    qp.reset()
    _, diag = qp.step(dyn.compute(q0, np.zeros_like(q0)))
    bad = {n: float(np.min(h)) for n, h in diag.h.items() if h.size and float(np.min(h)) < 0}
    rows = ", ".join(f"{n} (min h {v:.3g})" for n, v in sorted(bad.items())) or "none negative"
    msg = (f"bench controller: none of the {iterations} control steps from {prof.name}'s home "
           f"pose solved the QP without a fallback, so there is nothing to time or to compare "
           f"with CVXPY; hard rows violated at the start: {rows}")
    if "floor" in bad:
        msg += (f"; the home pose reaches below the profile's floor (floor_z "
                f"{prof.floor_z():g} m): write a profile with `boundary-learn robot init`, which "
                "measures [workspace] floor_z, or pass --no-floor")
    return msg


def _closed_loop(
    dyn: PinocchioDynamics, qp: Any, q0: np.ndarray, iterations: int, warmup: int,
    n_record: int = 0,
) -> dict[str, Any]:
    """Run ours in closed loop (plant step untimed); timings in ns and the first ``n_record``
    level-0 states (q, q̇, τ)."""
    dt = 1e-3
    q, dq = q0.copy(), np.zeros_like(q0)
    out: dict[str, Any] = {"step": [], "cpu": [], "dyn": [], "solve": [],
                           "levels": np.zeros(3, int), "passive": 0, "active": {},
                           "recorded": [], "not_level0": 0}
    qp.reset()
    for k in range(warmup + iterations):
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        state = dyn.compute(q, dq)
        t1 = time.perf_counter_ns()
        tau, diag = qp.step(state)
        t2 = time.perf_counter_ns()
        c1 = time.thread_time_ns()
        if k >= warmup:
            out["step"].append(t2 - t0)
            out["cpu"].append(c1 - c0)
            out["dyn"].append(t1 - t0)
            out["solve"].append(diag.solve_time_s)
            out["levels"][diag.fallback_level] += 1
            out["passive"] += int(diag.passive)
            for name in diag.active_constraints:
                out["active"][name] = out["active"].get(name, 0) + 1
            if diag.fallback_level != 0:
                out["not_level0"] += 1
            elif len(out["recorded"]) < n_record:
                lo, hi = diag._tau_bounds
                out["recorded"].append((q.copy(), dq.copy(), tau.copy(), lo.copy(), hi.copy()))
        ddq = dyn.forward_dynamics(q, dq, tau)
        dq = dq + dt * ddq
        q = q + dt * dq
    return out



def _cvxpy_on(recorded: list[Any], dyn: Any, qp: Any, cfg: ControllerConfig,
              cvxpy_solver: str, cvxpy_iterations: int, cvxpy_rebuild_iterations: int
              ) -> tuple[list[int], list[int], list[int], list[float]]:
    """CVXPY on the recorded states (same dynamics and constraint evaluation, then CVXPY):
    (step ns with the parametrised problem, its solve ns, step ns formulating the problem every
    step, |τ_cvxpy − τ_ours|∞ per solve)."""
    cvx: list[int] = []
    cvx_solve: list[int] = []
    rebuild: list[int] = []
    diffs: list[float] = []
    qp.reset()
    prob = qp.assemble(dyn.compute(*recorded[0][:2]))
    cvx_qp = _CvxpyQP(prob, cfg, cvxpy_solver)
    cvx_qp.solve(prob, recorded[0][3:])  # compiles the parametrised problem once (untimed)
    for j, (qj, dqj, tau_j, lo_j, hi_j) in enumerate(recorded):
        if j < cvxpy_iterations:
            t3 = time.perf_counter_ns()
            prob = qp.assemble(dyn.compute(qj, dqj))
            t4 = time.perf_counter_ns()
            tau_c = cvx_qp.solve(prob, (lo_j, hi_j))
            t5 = time.perf_counter_ns()
            cvx.append(t5 - t3)
            cvx_solve.append(t5 - t4)
            diffs.append(float(np.max(np.abs(tau_c - tau_j))))
        if j < cvxpy_rebuild_iterations:
            t6 = time.perf_counter_ns()
            tau_r = cvx_qp.solve_rebuilt(qp.assemble(dyn.compute(qj, dqj)), (lo_j, hi_j))
            rebuild.append(time.perf_counter_ns() - t6)
            diffs.append(float(np.max(np.abs(tau_r - tau_j))))
    return cvx, cvx_solve, rebuild, diffs


def _variant_models(prof: RobotProfile, robot: RobotModel, dyn0: Any, home: np.ndarray,
                    sca: Any, jsdf: Any, desc: dict[str, str], floor: bool
                    ) -> dict[str, tuple[Any, Any, dict[str, str], bool]]:
    """{variant: (SCA, JSDF, their description, floor rows)} the headline loop is repeated
    with: the small control models, the headline models with the floor toggled, both with full
    Hessians, and the profile's pairwise SCA where it has one."""
    sca_c, jsdf_c, desc_c = _load_evaluators(prof, robot, dyn0, home, None, None, control=True)
    hess = directional_from_hessian
    runs: dict[str, tuple[Any, Any, dict[str, str], bool]] = {
        "control_models": (sca_c, jsdf_c, desc_c, floor),
        "headline_models_without_floor" if floor else "headline_models_with_floor":
            (sca, jsdf, desc, not floor),
        "headline_models_full_hessians": (hess(sca), hess(jsdf), desc, floor),
        "control_models_full_hessians": (hess(sca_c), hess(jsdf_c), desc_c, floor),
    }
    pw = _pairwise_sca(prof, robot)
    if pw is not None:  # the pairwise form with the headline JSDF
        runs["pairwise_sca"] = (pw[0], jsdf, {**desc, "sca": pw[1]}, floor)
    return runs




def _cvxpy_rows(cvxpy_solver: str, s_reb: dict[str, float], s_cvx: dict[str, float],
                cvx_solve_med: float, med: float, solve_med: float) -> dict[str, Any]:
    """The result's CVXPY rows (formulated every step; parametrised) and the ratios to ours."""
    ratio = s_reb["median_us"] / med
    return {
        "cvxpy_rebuild": {
            "solver": cvxpy_solver,
            "what": "CVXPY problem formulated and solved every step (the paper's simulation)",
            "step_median_us": s_reb["median_us"],
            "step_p99_us": s_reb["p99_us"],
            "step_max_us": s_reb["max_us"],
            "n": s_reb["n"],
        },
        "cvxpy": {
            "solver": cvxpy_solver,
            "what": "CVXPY problem with Parameters (DPP), compiled once, re-solved every step",
            "step_median_us": s_cvx["median_us"],
            "step_p99_us": s_cvx["p99_us"],
            "step_max_us": s_cvx["max_us"],
            "solve_median_us": cvx_solve_med,
            "n": s_cvx["n"],
        },
        "ratios": {
            "step_vs_cvxpy": ratio,
            "step_vs_cvxpy_parametrized": s_cvx["median_us"] / med,
            "qp_solve_vs_cvxpy": cvx_solve_med / solve_med,
        },
    }



def _targets(med: float, ratio: float, p99: float) -> dict[str, Any]:
    """The targets and whether the headline meets them (median, p99, ratio to CVXPY)."""
    return {"targets": {"step_median_us_max": TARGET_MEDIAN_US,
                        "step_p99_us_max": TARGET_P99_US, "step_vs_cvxpy_min": TARGET_RATIO},
            "meets_targets": bool(med <= TARGET_MEDIAN_US and ratio >= TARGET_RATIO
                                  and p99 <= TARGET_P99_US)}


def _result(robot: str, iterations: int, loop: dict[str, Any], qp: Any, desc: dict[str, str],
            headline: str, evaluator: str, cvxpy_solver: str,
            cvxpy_runs: tuple[list[int], list[int], list[int], list[float]],
            variant_res: dict[str, Any], pinned: int | None) -> dict[str, Any]:
    """The benchmark's result (keys: :func:`run`) from the timed loops."""
    cvx, cvx_solve, rebuild, diffs = cvxpy_runs
    s_ours = _stats(loop["step"])
    s_cvx = _stats(cvx)
    s_reb = _stats(rebuild)
    t_solve = loop["solve"]
    solve_med = float(np.median(t_solve)) * 1e6 if t_solve else float("nan")
    dyn_med = float(np.median(loop["dyn"])) / 1e3 if loop["dyn"] else float("nan")
    cvx_solve_med = _stats(cvx_solve)["median_us"]
    med = s_ours["median_us"]
    ratio = s_reb["median_us"] / med
    for v in variant_res.values():
        v["vs_headline"] = v["step_median_us"] / med
    return {
        "robot": robot,
        "iterations": iterations,
        "cvxpy_compared_on": "steps ours solved at fallback level 0 (same QP); "
        f"{loop['not_level0']} steps with a fallback were not given to CVXPY",
        "control_rate_hz": 1000.0,
        "solver": qp.solver_name,
        "evaluators": desc,
        "headline": headline,
        "evaluator_backend": evaluator,
        "curvature": "directional (exact q̇ᵀ∇²h q̇ by second-order forward mode; no n×n Hessian)",
        "constraints": [b.name for b in qp.barriers] + ["torque_limits", "torque_rate"],
        "qp_size": {
            "variables": qp.n + (qp._layout.ns if qp._layout else 0),
            "rows": qp._layout.m if qp._layout else 0,
        },
        "step_median_us": med,
        "step_p99_us": s_ours["p99_us"],
        "step_max_us": s_ours["max_us"],
        "step_mean_us": s_ours["mean_us"],
        "step_p99_cpu_us": _stats(loop["cpu"])["p99_us"],
        "step_median_cpu_us": float(np.median(loop["cpu"])) / 1e3,
        "breakdown_median_us": {
            "dynamics": dyn_med,
            "qp_solve": solve_med,
            "law_constraints_assembly_diagnostics": med - dyn_med - solve_med,
        },
        **_cvxpy_rows(cvxpy_solver, s_reb, s_cvx, cvx_solve_med, med, solve_med),
        "max_abs_tau_diff_Nm": max(diffs) if diffs else float("nan"),
        "variants": variant_res,
        "fallback_levels": {str(i): int(v) for i, v in enumerate(loop["levels"])},
        "passive_fraction": loop["passive"] / max(iterations, 1),
        "active_fraction": {k: v / max(iterations, 1) for k, v in sorted(loop["active"].items())},
        "gc_disabled_while_timing": True,
        "pinned_cpu": pinned,
        "cpu_count": os.cpu_count(),
        **_targets(med, ratio, s_ours["p99_us"]),
    }



def _on_backend(sca: Any, jsdf: Any, desc: dict[str, str], evaluator: str) -> tuple[Any, Any]:
    """The learned models (not the analytic stand-ins) on the ``evaluator`` back-end (the
    numpy evaluators themselves for ``"numpy"``); ``desc`` records the choice."""
    if evaluator == "numpy":
        return sca, jsdf
    from boundary_learn.export.c.compiled import select_backend

    for kind in ("sca", "jsdf"):
        if desc[kind].startswith("model file"):
            if kind == "sca":
                sca = select_backend(sca, evaluator)
            else:
                jsdf = select_backend(jsdf, evaluator)
            desc[kind] += f" ({evaluator} evaluator)"
    return sca, jsdf


def _constraint_names(lim: Any, sca: Any, jsdf: Any, with_floor: bool) -> tuple[str, ...]:
    """The campaign's constraints for the arm's known limits and the given models (and the
    floor rows when ``with_floor``)."""
    from boundary_learn.control import legacy_constraints
    from boundary_learn.control.constraints.registry import finite_any

    def known(a: np.ndarray) -> np.ndarray | None:
        return a if finite_any(a) else None

    names = legacy_constraints(velocity_limits=known(lim.velocity), sca=sca, jsdf=jsdf,
                               acceleration_limits=known(lim.acceleration),
                               torque_rate_limits=known(lim.torque_rate))
    return (*names, "floor") if with_floor else names


def run(
    *,
    iterations: int = 3000,
    warmup: int = 100,
    cvxpy_iterations: int = 300,
    cvxpy_rebuild_iterations: int = 100,
    cvxpy_solver: str = "CLARABEL",
    solver: str = "daqp",
    sca_path: Path | None = None,
    jsdf_path: Path | None = None,
    variants: bool = True,
    seed: int = 0,
    profile: RobotProfile | str = "panda",
    robot: RobotModel | None = None,
    evaluator: str = "numpy",
    floor: bool = True,
) -> dict[str, Any]:
    """Run the benchmark (see the module docstring); return timings (µs), ratios, agreement.

    ``profile``: the robot (a :class:`RobotProfile` or a bundled name); ``robot``: its already
    built model (default ``profile.robot()``).

    Keys: ``step_median_us``, ``step_p99_us``, ``step_max_us`` (ours, full step, the campaign's
    models and constraints unless ``sca_path``/``jsdf_path`` are given; ``floor=False``: without
    the floor rows), ``headline`` (what the headline row runs), ``cvxpy_rebuild`` / ``cvxpy``
    (same, per step),
    ``breakdown_median_us``, ``ratios`` (``step_vs_cvxpy`` — against CVXPY formulated and solved
    each step —, ``step_vs_cvxpy_parametrized``, ``qp_solve_vs_cvxpy``), ``max_abs_tau_diff_Nm``,
    ``variants`` (same loop with the control models, without the floor rows and with full
    Hessians; ``variants=False`` skips them), run statistics (fallback levels, passive
    fraction, active constraints), ``evaluators`` and ``targets``.

    ``evaluator="c"``: the learned models (not the analytic stand-ins) run on the compiled
    back-end (generated C, :mod:`boundary_learn.export.c`); the same run then also times the
    headline loop with the numpy evaluators (``variants.numpy_evaluators``), so the ratio is
    measured on one machine state. ``evaluator_backend`` records the choice.
    """
    if iterations < 1 or cvxpy_iterations < 1 or cvxpy_rebuild_iterations < 1:
        raise ValueError("iterations, cvxpy_iterations and cvxpy_rebuild_iterations must be >= 1")
    rng = np.random.default_rng(seed)
    prof = RobotProfile.bundled(profile) if isinstance(profile, str) else profile
    robot = robot or prof.robot()
    dyn0 = PinocchioDynamics.from_robot(robot)
    home = prof.home_q(robot)
    sca_np, jsdf_np, desc = _load_evaluators(prof, robot, dyn0, home, sca_path, jsdf_path)
    sca, jsdf = _on_backend(sca_np, jsdf_np, desc, evaluator)
    cfg = ControllerConfig()
    x_home = dyn0.compute(home, np.zeros(dyn0.n)).x
    ds = LinearDS(x_home + X_STAR_OFFSET, 5.0)
    obstacle = (x_home + OBSTACLE_OFFSET, OBSTACLE_RADIUS)
    lim = prof.arm_limits(robot)

    def constraints(with_floor: bool) -> tuple[str, ...]:
        return _constraint_names(lim, sca, jsdf, with_floor)

    dyn, qp = controller_for(prof, ds, robot=robot, config=cfg, sca=sca, jsdf=jsdf,
                             obstacles=[obstacle], solver=solver, constraints=constraints(floor))
    q0 = home + 0.01 * rng.standard_normal(dyn.n)
    n_shadow = max(cvxpy_iterations, cvxpy_rebuild_iterations)
    gc_was = gc.isenabled()
    gc.collect()
    gc.disable()
    variant_res: dict[str, Any] = {}
    # "one core": the process (and any BLAS threads) is pinned to one CPU while timing (Linux)
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    pinned = None
    if affinity:
        pinned = max(affinity)
        os.sched_setaffinity(0, {pinned})
    try:
        # 1) ours, closed loop; the plant step is outside the timed region
        loop = _closed_loop(dyn, qp, q0, iterations, warmup, n_shadow)
        recorded = loop["recorded"]
        if not recorded:
            from boundary_learn.errors import ConfigError

            raise ConfigError(_no_level0_message(dyn, qp, q0, prof, iterations))
        # 2) CVXPY on the same states (same dynamics + constraint evaluation, then CVXPY)
        cvx, cvx_solve, rebuild, diffs = _cvxpy_on(recorded, dyn, qp, cfg, cvxpy_solver,
                                                   cvxpy_iterations, cvxpy_rebuild_iterations)
        # 3) the same loop with other evaluators (same run, same machine state)
        runs: dict[str, tuple[Any, Any, dict[str, str], bool]] = {}
        if evaluator != "numpy":  # the headline models on numpy, for the same-run ratio
            runs["numpy_evaluators"] = (sca_np, jsdf_np, {k: v.split(" (")[0]
                                                          for k, v in desc.items()}, floor)
        if variants:
            runs.update(_variant_models(prof, robot, dyn0, home, sca, jsdf, desc, floor))
        for name, (s_ev, j_ev, d_ev, fl) in runs.items():
            dyn_v, qp_v = controller_for(prof, ds, robot=robot, config=cfg, sca=s_ev,
                                         jsdf=j_ev, obstacles=[obstacle], solver=solver,
                                         constraints=constraints(fl))
            st = _stats(_closed_loop(dyn_v, qp_v, q0, max(iterations // 2, 1), warmup)["step"])
            variant_res[name] = {
                "evaluators": d_ev,
                "curvature": "full Hessians" if "hessian" in name else "directional",
                "floor": fl, "step_median_us": st["median_us"], "step_p99_us": st["p99_us"],
                "step_max_us": st["max_us"], "n": st["n"],
            }
    finally:
        if gc_was:
            gc.enable()
        if affinity:
            os.sched_setaffinity(0, affinity)
    headline = ("the campaign's controller: its models (the profile's [models] sca, jsdf, "
                "as simulate() and campaign load them) and constraints"
                + (" (with the floor rows)" if floor else " without the floor rows")
                if sca_path is None and jsdf_path is None else
                "the model files given (--sca-model / --jsdf-model)")
    return _result(prof.name, iterations, loop, qp, desc, headline, evaluator, cvxpy_solver,
                   (cvx, cvx_solve, rebuild, diffs), variant_res, pinned)

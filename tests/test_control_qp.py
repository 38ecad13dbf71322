"""The R-CBF-QP: τ = τ_ref when nothing binds, back-ends agree, soft slacks, the fallback order,
torque limits, and clear errors for bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from control_arms import Arm, arm_of

from boundary_learn.control import (
    FALLBACK_LEVELS,
    RCBFQP,
    ControllerConfig,
    JointLimitBarrier,
    LinearDS,
    PassiveDSLaw,
    PinocchioDynamics,
    QPResult,
    QPSolver,
    RobotState,
    SphereJSDF,
    TanhMLPSCA,
    TorqueLimits,
    available_solvers,
    build_controller,
    make_solver,
)

SOLVERS = available_solvers()


@pytest.fixture(scope="module")
def HOME(a: Arm) -> np.ndarray:
    return a.home


@pytest.fixture(scope="module")
def sca(a: Arm) -> TanhMLPSCA:
    return TanhMLPSCA.random(a.dyn.joint_names, seed=0, value_at=a.home, value=5.0)


@pytest.fixture(scope="module")
def jsdf(a: Arm) -> SphereJSDF:
    return a.jsdf(radii=0.06)


def _controller(dyn: PinocchioDynamics, sca: TanhMLPSCA, jsdf: SphereJSDF, *,
                x_star: np.ndarray, obstacles: list, solver: object = "daqp",
                torque: TorqueLimits | None = None, cfg: ControllerConfig | None = None) -> RCBFQP:
    tl = torque or arm_of(dyn).torque_limits()  # the profile's torque limits
    return build_controller(
        LinearDS(x_star, 5.0), lower=dyn.lower, upper=dyn.upper,
        torque_limits=tl, config=cfg or ControllerConfig(),
        joint_names=dyn.joint_names, sca=sca, jsdf=jsdf, obstacles=obstacles,
        solver=solver,  # type: ignore[arg-type]
    )


def test_solvers_available() -> None:
    assert "daqp" in SOLVERS and "quadprog" in SOLVERS
    assert make_solver("auto").name == "daqp"
    with pytest.raises(ValueError, match="unknown QP solver"):
        make_solver("nope")


@pytest.mark.parametrize("solver", SOLVERS)
def test_no_active_constraint_returns_tau_ref(solver: str, dyn: PinocchioDynamics,
                                              sca: TanhMLPSCA, jsdf: SphereJSDF,
                                              HOME: np.ndarray) -> None:
    s0 = dyn.compute(HOME, np.zeros(dyn.n))
    qp = _controller(dyn, sca, jsdf, x_star=s0.x + np.array([0.02, -0.01, 0.01]),
                     obstacles=[([1.5, 1.5, 1.5], 0.1)], solver=solver)
    dq = np.array([0.05, -0.05, 0.02, 0.05, -0.1, 0.05, 0.1])[:dyn.n]
    for s in (s0, dyn.compute(HOME + 0.05, dq)):
        tau, diag = qp.step(s)
        assert diag.fallback_level == 0 and diag.fallback_reason == ""
        np.testing.assert_allclose(tau, diag.tau_ref, atol=1e-8)
        assert diag.passive
        assert diag.active_constraints == []
        assert diag.max_slack <= 1e-10
        assert set(diag.h) == {"joint_limits", "self_collision", "external_collision",
                               "singularity"}
        assert all(v.min() > 0 for v in diag.h.values())


def test_backends_agree_on_active_problems(dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                           jsdf: SphereJSDF, rng: np.random.Generator,
                                           HOME: np.ndarray) -> None:
    if len(SOLVERS) < 2:
        pytest.skip("needs two back-ends")
    x_star = dyn.compute(HOME, np.zeros(dyn.n)).x + np.array([0.14, -0.3, -0.14])
    obst = [(jsdf.centres(HOME)[-2] + [0.0, -0.05, -0.02], 0.05)]
    qa = _controller(dyn, sca, jsdf, x_star=x_star, obstacles=obst, solver="daqp")
    qb = _controller(dyn, sca, jsdf, x_star=x_star, obstacles=obst, solver="quadprog")
    n_active = 0
    for _ in range(20):
        s = dyn.compute(HOME + rng.uniform(-0.2, 0.2, dyn.n), rng.uniform(-1, 1, dyn.n))
        ta, da = qa.step(s)
        tb, db = qb.step(s)
        assert da.fallback_level == db.fallback_level
        np.testing.assert_allclose(ta, tb, atol=1e-5)
        n_active += bool(da.active_constraints)
    assert n_active >= 5


def test_soft_constraint_relaxed_by_slack(dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                          jsdf: SphereJSDF, HOME: np.ndarray) -> None:
    last = len(jsdf.link_names) - 1
    # obstacle 1 cm from the last body's sphere centre, deep inside it: a row asking for more
    # acceleration than its slack penalty makes worth paying (both quadratic: δ > 0, τ ≠ τ_ref)
    c = jsdf.centres(HOME)[last] + [0.01, 0.0, 0.0]
    qp = _controller(dyn, sca, jsdf, x_star=np.array([0.3, 0.0, 0.5]), obstacles=[(c, 0.05)])
    s = dyn.compute(HOME, np.zeros(dyn.n))
    tau, diag = qp.step(s)
    assert diag.fallback_level == 0 and not diag.passive
    assert diag.slacks["external_collision"][last] > 0
    assert "external_collision" in diag.active_constraints
    assert diag.h["external_collision"][last] < 0
    # the hard rows still hold at the solution
    prob_rows = [con for con in qp.assemble(s).constraints if not con.soft]
    for con in prob_rows:
        assert np.all(con.G @ tau - con.h <= 1e-6 * (1 + np.abs(con.h)))


def test_infeasible_hard_rows_fall_back_to_relaxation(dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                                      jsdf: SphereJSDF,
                                                      HOME: np.ndarray) -> None:
    weak = TorqueLimits.symmetric([2.0] * dyn.n)
    qp = _controller(dyn, sca, jsdf, x_star=np.array([0.3, 0.3, 0.5]), obstacles=[],
                     torque=weak)
    q = HOME.copy()
    q[0] = dyn.upper[0] - 0.06  # h⁺ = 0.01 rad, moving at 5 rad/s towards the limit
    dq = np.zeros(dyn.n)
    dq[0] = 5.0
    tau, diag = qp.step(dyn.compute(q, dq))
    assert diag.fallback_level == 1
    assert "level 0 infeasible" in diag.fallback_reason
    assert np.isfinite(tau).all()
    assert np.all(tau <= weak.upper) and np.all(tau >= weak.lower)
    assert diag.hard_slacks["joint_limits"][0] > 0  # the joint-1 upper row is the one relaxed
    assert tau[0] == pytest.approx(weak.lower[0])  # brakes joint 1 as hard as allowed
    assert not diag.passive
    assert 1 in FALLBACK_LEVELS


class _FailingSolver(QPSolver):
    name = "failing"

    def solve(self, P, c, A, b, lb, ub) -> QPResult:  # type: ignore[no-untyped-def]
        return QPResult(None, "failed", 0, "always fails")


def test_solver_failure_falls_back_to_braking(dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                              jsdf: SphereJSDF, HOME: np.ndarray) -> None:
    qp = _controller(dyn, sca, jsdf, x_star=np.array([0.3, 0.3, 0.5]), obstacles=[],
                     solver=_FailingSolver)
    dq = np.array([1.0, -1.0, 0.5, 0.8, -2.0, 2.0, 3.0])[:dyn.n]
    s = dyn.compute(HOME, dq)
    tau, diag = qp.step(s)
    assert diag.fallback_level == 2 and "braking" in diag.fallback_reason
    expected = np.clip(s.nle - s.H @ (10.0 * dq), -qp.torque_limits.upper, qp.torque_limits.upper)
    np.testing.assert_allclose(tau, expected)
    assert diag.solver == "failing"


def test_random_states_give_finite_bounded_torques(dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                                   jsdf: SphereJSDF, a: Arm,
                                                   rng: np.random.Generator) -> None:
    tl = a.torque_limits()
    qp = _controller(dyn, sca, jsdf, x_star=np.array([0.4, -0.2, 0.4]), obstacles=[
        ([0.4, 0.0, 0.5], 0.1)])
    levels = np.zeros(3, int)
    for _ in range(150):
        q = rng.uniform(dyn.lower - 0.05, dyn.upper + 0.05)  # some outside the limits
        dq = rng.uniform(-3, 3, dyn.n)
        qp.torque_limits = tl
        qp.barriers[2].set_obstacles([(rng.uniform(-0.6, 0.8, 3), rng.uniform(0, 0.3))])
        tau, diag = qp.step(dyn.compute(q, dq))
        assert np.isfinite(tau).all()
        assert np.all(tau <= tl.upper + 1e-12) and np.all(tau >= tl.lower - 1e-12)
        assert all(np.isfinite(v).all() for v in diag.h.values())
        levels[diag.fallback_level] += 1
    assert levels[0] > 0 and levels[2] == 0


def test_bad_input_raises_clear_value_error(dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                            jsdf: SphereJSDF, HOME: np.ndarray) -> None:
    n = dyn.n
    qp = _controller(dyn, sca, jsdf, x_star=np.array([0.3, 0.0, 0.5]), obstacles=[])
    s = dyn.compute(HOME, np.zeros(n))
    hand = RobotState(q=s.q.copy(), dq=s.dq.copy(), H=s.H, nle=s.nle.copy(), G=s.G, x=s.x,
                      J=s.J, dJ=s.kinematic_hessian(), Jdot=s.Jdot, Jddot=s.Jddot)
    qp.step(hand)  # a hand-made (untrusted) state is validated and works
    hand.nle[2] = np.nan
    with pytest.raises(ValueError, match="nle"):
        qp.step(hand)
    m = n - 1
    bad = RobotState(q=np.zeros(m), dq=np.zeros(m), H=np.eye(m), nle=np.zeros(m),
                     G=np.zeros(m), x=np.zeros(3), J=np.zeros((3, m)))
    with pytest.raises(ValueError, match="joints"):
        qp.step(bad)
    with pytest.raises(ValueError, match="shape"):
        qp.step(RobotState(q=s.q, dq=np.zeros(3), H=s.H, nle=s.nle, G=s.G, x=s.x, J=s.J))

    class NaNSCA:
        joint_names = dyn.joint_names
        n_joints = n

        def evaluate(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
            return float("nan"), np.zeros(n), np.zeros((n, n))

    qn = _controller(dyn, NaNSCA(), jsdf, x_star=np.array([0.3, 0.0, 0.5]),  # type: ignore
                     obstacles=[])
    with pytest.raises(ValueError, match="self_collision"):
        qn.step(s)


def test_resizes_when_obstacles_change_and_diagnostics_serialise(
        dyn: PinocchioDynamics, sca: TanhMLPSCA, jsdf: SphereJSDF, HOME: np.ndarray) -> None:
    n, L = dyn.n, len(jsdf.link_names)
    qp = _controller(dyn, sca, jsdf, x_star=np.array([0.3, 0.0, 0.5]), obstacles=[])
    s = dyn.compute(HOME, np.zeros(n))
    _, d0 = qp.step(s)
    assert d0.slacks["external_collision"].shape == (0,)
    qp.barriers[2].set_obstacles([([0.5, 0, 0.5], 0.1), ([0.0, 0.5, 0.5], 0.1)])
    _, d1 = qp.step(s)
    assert d1.slacks["external_collision"].shape == (2 * L,)
    assert qp.assemble(s).A.shape == (2 * n + 1 + 2 * L + 1, n + 2 * L + 1)
    json.dumps(d1.to_dict())
    assert d1.solve_time_s > 0 and d1.step_time_s >= d1.solve_time_s


def test_config_reaches_every_barrier(dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                      jsdf: SphereJSDF, a: Arm) -> None:
    cfg = ControllerConfig(k1_jl=11, k2_jl=12, eps_jl=0.07, k1_sca=13, eps_sca=0.2, k1_eca=14,
                           eps_eca=0.03, eca_weight=7.0, k1_sa=15, eps_sa=0.01, sa_weight=9.0)
    qp = _controller(dyn, sca, jsdf, x_star=np.zeros(3), obstacles=[([1, 1, 1], 0.1)], cfg=cfg)
    jl, sc, ec, sa = qp.barriers
    assert (jl.k1, jl.k2, jl.eps) == (11, 12, 0.07)  # type: ignore[attr-defined]
    assert (sc.k1, sc.eps) == (13, 0.2)  # type: ignore[attr-defined]
    assert (ec.k1, ec.eps) == (14, 0.03)  # type: ignore[attr-defined]
    assert (sa.k1, sa.eps) == (15, 0.01)  # type: ignore[attr-defined]
    np.testing.assert_allclose(ec.slack_weights(), 7.0)  # type: ignore[arg-type]
    np.testing.assert_allclose(sa.slack_weights(), [9.0])  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ControllerConfig(k1_jl=0.0)
    with pytest.raises(ValueError):
        RCBFQP(PassiveDSLaw(LinearDS(np.zeros(3))), [JointLimitBarrier(dyn.lower, dyn.upper)] * 2,
               a.torque_limits())


def test_assembled_rows_equal_each_barriers_own_rows(dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                                     jsdf: SphereJSDF, HOME: np.ndarray,
                                                     rng: np.random.Generator) -> None:
    n = dyn.n
    qp = _controller(dyn, sca, jsdf, x_star=np.array([0.4, -0.2, 0.4]),
                     obstacles=[([0.4, 0.0, 0.5], 0.1), ([0.2, -0.3, 0.3], 0.05)])
    s = dyn.compute(HOME + rng.uniform(-0.3, 0.3, n), rng.uniform(-1, 1, n))
    prob = qp.assemble(s)
    for b, con, sl in zip(qp.barriers, prob.constraints, prob.slices, strict=True):
        own = b.compute_qp_inequalities(s)
        np.testing.assert_allclose(con.G, own.G, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(con.h, own.h, rtol=1e-12, atol=1e-12)
        assert con.soft == own.soft and con.row_names == own.row_names
        if b.soft:
            np.testing.assert_allclose(prob.A[sl, :n], own.G, rtol=1e-12, atol=1e-14)
        else:  # hard rows are scaled to unit norm
            np.testing.assert_allclose(np.linalg.norm(prob.A[sl, :n], axis=1), 1.0)

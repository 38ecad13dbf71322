"""Limits of the real arm in the R-CBF-QP: joint-velocity CBF rows, the torque-rate box, soft
joint-acceleration rows, the Gauss-metric objective and a fallback that never jumps."""

from __future__ import annotations

import numpy as np
import pytest
from control_arms import Arm

from boundary_learn.control import (
    ControllerConfig,
    JointAccelerationLimit,
    JointVelocityBarrier,
    LinearDS,
    PinocchioDynamics,
    TanhMLPSCA,
    TorqueLimits,
    TorqueRateLimit,
    build_controller,
)

#: joint accelerations (rad/s²) for a profile that publishes none (UR5): the rows' math is the same
ASSUMED_ACCELERATION = 10.0


class Limits:
    """The arm's profile limits; an unknown acceleration limit replaced by ASSUMED_ACCELERATION."""

    def __init__(self, a: Arm) -> None:
        lim = a.limits
        self.velocity, self.torque, self.torque_rate = lim.velocity, lim.torque, lim.torque_rate
        self.acceleration = np.where(np.isfinite(lim.acceleration), lim.acceleration,
                                     ASSUMED_ACCELERATION)


@pytest.fixture(scope="module")
def LIM(a: Arm) -> Limits:
    return Limits(a)


@pytest.fixture(scope="module")
def HOME(a: Arm) -> np.ndarray:
    return a.home


def _ctrl(a: Arm, *, x_star=(0.0, 0.3, 0.0), cfg=None, sca=None, jsdf=None,
          obstacles=(), rate=True, acc=True, velocity=True, singularity=True, joint_limits=True):
    """x_star relative to the end effector at home (m)."""
    dyn, lim = a.dyn, Limits(a)
    return build_controller(
        LinearDS(a.x_home() + np.asarray(x_star, float), 5.0), lower=dyn.lower, upper=dyn.upper,
        torque_limits=TorqueLimits.symmetric(lim.torque), config=cfg or ControllerConfig(),
        joint_names=dyn.joint_names, sca=sca, jsdf=jsdf, obstacles=list(obstacles),
        velocity_limits=lim.velocity if velocity else None,
        torque_rate_limits=lim.torque_rate if rate else None,
        acceleration_limits=lim.acceleration if acc else None, solver="daqp",
        singularity=singularity, joint_limits=joint_limits,
    )


def test_velocity_rows_are_first_order_cbf(dyn: PinocchioDynamics, LIM: Limits,
                                           HOME: np.ndarray) -> None:
    n = dyn.n
    b = JointVelocityBarrier(LIM.velocity, k=20.0, margin=0.9)
    dq = np.linspace(-2.0, 2.0, n)
    s = dyn.compute(HOME, dq)
    con = b.compute_qp_inequalities(s)
    v = 0.9 * LIM.velocity
    np.testing.assert_allclose(con.barrier, np.r_[v - dq, v + dq])
    # G τ ≤ h ⇔ ∓q̈ ≥ −k(v̄ ∓ q̇) with q̈ = H⁻¹(τ − bias)
    rng = np.random.default_rng(0)
    for _ in range(20):
        tau = rng.uniform(-10, 10, n)
        ddq = s.mass_inverse @ (tau - s.bias)
        lhs = np.r_[-ddq, ddq] + 20.0 * con.barrier  # ḣ + k h
        np.testing.assert_allclose(con.h - con.G @ tau, lhs, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError):
        JointVelocityBarrier(LIM.velocity, margin=1.5)


def test_torque_rate_box_is_intersection_and_never_empty() -> None:
    r = TorqueRateLimit(np.full(3, 1000.0), 1e-3, margin=1.0)
    lo, hi = r.box(np.array([0.0, 86.5, -200.0]), -np.array([87.0, 87, 87]),
                   np.array([87.0, 87, 87]))
    np.testing.assert_allclose(lo, [-1.0, 85.5, -87.0])
    np.testing.assert_allclose(hi, [1.0, 87.0, -86.0])  # prev clipped into the box first
    assert np.all(lo <= hi)


def test_torque_rate_holds_from_gravity_and_every_step(a: Arm, LIM: Limits) -> None:
    dyn = a.dyn
    qp = _ctrl(a, x_star=(0.3, 0.4, -0.3))
    q, dq = a.home.copy(), np.zeros(a.n)
    prev = dyn.compute(q, dq).G  # the arm holds gravity before the first command
    step_max = 0.98 * LIM.torque_rate * 1e-3
    for _ in range(300):
        s = dyn.compute(q, dq)
        tau, _diag = qp.step(s)
        assert np.all(np.abs(tau - prev) <= step_max + 1e-9)
        prev = tau
        dq = dq + 1e-3 * dyn.forward_dynamics(q, dq, tau)
        q = q + 1e-3 * dq
    assert np.abs(dq).max() <= 0.9 * LIM.velocity.max() + 1e-6
    qp.reset()
    assert qp.last_command is None


@pytest.mark.parametrize("variant", ["velocity+rate, k_vel=20", "velocity+rate+acceleration"])
def test_velocity_limit_holds_when_the_ds_asks_for_more(a: Arm, LIM: Limits,
                                                        variant: str) -> None:
    """A fast DS (K = 50, far target): unconstrained it exceeds the arm's joint speeds. The
    default k_vel = 50 s⁻¹ relies on the acceleration rows (bounded q̈ can be unwound inside the
    rate box before q̇ reaches v̄); without them k_vel = 20 s⁻¹ holds."""
    dyn, HOME = a.dyn, a.home
    acc = "acceleration" in variant
    cfg = ControllerConfig() if acc else ControllerConfig(k_vel=20.0)
    kw = {"velocity_limits": LIM.velocity, "torque_rate_limits": LIM.torque_rate,
          "acceleration_limits": LIM.acceleration if acc else None}
    peaks = []
    for c in (kw, {}):
        qp = build_controller(
            LinearDS(a.x_home() + np.array([-0.6, -0.5, -0.2]), 50.0), lower=dyn.lower,
            upper=dyn.upper,
            torque_limits=TorqueLimits.symmetric(LIM.torque), joint_names=dyn.joint_names,
            singularity=False, config=cfg, **c)  # type: ignore[arg-type]
        q, dq = HOME.copy(), np.zeros(dyn.n)
        peak, levels = 0.0, 0
        for _ in range(1500):
            tau, diag = qp.step(dyn.compute(q, dq))
            levels += diag.fallback_level
            dq = dq + 1e-3 * dyn.forward_dynamics(q, dq, tau)
            q = q + 1e-3 * dq
            peak = max(peak, float(np.max(np.abs(dq) / LIM.velocity)))
        peaks.append(peak)
        if c:
            assert levels == 0
    assert peaks[1] > 1.0  # the test can fail: without the rows the limit is exceeded
    assert peaks[0] <= 0.9 + 1e-3


def test_acceleration_rows_soft_and_exact(dyn: PinocchioDynamics, LIM: Limits,
                                          HOME: np.ndarray) -> None:
    n = dyn.n
    b = JointAccelerationLimit(LIM.acceleration, margin=0.9, slack_weight=10.0)
    s = dyn.compute(HOME, np.ones(n))
    con = b.compute_qp_inequalities(s)
    assert con.soft and con.n_rows == 2 * n
    ddq = np.zeros(n)
    ddq[:2], ddq[-1] = (1.0, -2.0), 30.0  # the last joint beyond its limit
    tau = s.bias + s.H @ ddq
    res = con.h - con.G @ tau  # ≥ 0 ⇔ within the limits
    amax = 0.9 * LIM.acceleration
    np.testing.assert_allclose(res[:n], amax - ddq, atol=1e-8)
    assert res[n - 1] < 0 and np.all(res[: n - 1] > 0) and np.all(res[n:] > 0)


def test_gauss_objective_reaction_is_along_the_gradient(a: Arm) -> None:
    """With Q = H⁻¹ one active hard row changes τ by a multiple of ∇h (workless on h = const)."""
    dyn, HOME, n = a.dyn, a.home, a.n
    sca = TanhMLPSCA.random(dyn.joint_names, seed=0, value_at=HOME, value=0.02)
    qp = _ctrl(a, x_star=(0.0, 0.0, 0.083), sca=sca, rate=False, acc=False, velocity=False,
               singularity=False, joint_limits=False)
    rng = np.random.default_rng(1)
    found = 0
    for _ in range(60):
        s = dyn.compute(HOME + rng.uniform(-0.05, 0.05, n), rng.uniform(-0.5, 0.5, n))
        tau, diag = qp.step(s)
        if diag.active_constraints == ["self_collision"] and diag.fallback_level == 0:
            g = sca.evaluate(s.q)[1]
            d = tau - diag.tau_ref
            cos = float(d @ g / (np.linalg.norm(d) * np.linalg.norm(g)))
            assert cos > 1 - 1e-6
            found += 1
    assert found >= 3


def test_fallback_respects_rate_box_and_brakes(a: Arm, LIM: Limits) -> None:
    """Infeasible hard rows: level 1, inside the rate box (no torque jump)."""
    dyn = a.dyn
    qp = _ctrl(a, acc=False)
    q = a.home.copy()
    q[0] = dyn.upper[0] - 0.06
    dq = np.zeros(a.n)
    dq[0] = 2.0  # heading into the joint-1 limit faster than 1 N·m/ms can stop
    s = dyn.compute(q, dq)
    qp.last_command = s.G.copy()
    tau, diag = qp.step(s)
    assert diag.fallback_level == 1
    assert np.all(np.abs(tau - s.G) <= 0.98 * LIM.torque_rate * 1e-3 + 1e-9)
    assert tau[0] < s.G[0]  # braking joint 1 as fast as the box allows


def test_acceleration_rows_one_slack_per_joint(a: Arm, LIM: Limits) -> None:
    dyn, n = a.dyn, a.n
    qp = _ctrl(a, x_star=(0.3, 0.4, -0.3), rate=False)  # far target: large accelerations asked
    s = dyn.compute(a.home, np.zeros(n))
    prob = qp.assemble(s)
    sl = [b.name for b in qp.barriers].index("joint_acceleration")
    assert prob.slices[sl].stop - prob.slices[sl].start == 2 * n
    assert prob.slack_map is not None and prob.slack_map.shape == (2 * n + 1, n + 1)  # + C4's
    assert prob.n_soft == n + 1
    tau, diag = qp.step(s)
    d = diag.slacks["joint_acceleration"]
    assert d.shape == (2 * n,) and d.max() > 0
    np.testing.assert_array_equal(d[:n], d[n:])  # joint j's two rows share slack j
    ddq = s.mass_inverse @ (tau - s.bias)
    excess = np.maximum(np.abs(ddq) - 0.9 * LIM.acceleration, 0.0)
    np.testing.assert_allclose(d[:n], excess, atol=1e-6 * (1 + excess.max()))


def test_squashed_sca_barrier_value_gradient_curvature(dyn: PinocchioDynamics,
                                                       HOME: np.ndarray) -> None:
    from boundary_learn.control import SelfCollisionBarrier

    sca = TanhMLPSCA.random(dyn.joint_names, seed=3, value_at=HOME, value=4.0)
    plain = SelfCollisionBarrier(sca, eps=0.5)
    sq = SelfCollisionBarrier(sca, eps=0.5, squash=2.0)
    rng = np.random.default_rng(2)
    q = HOME + rng.uniform(-0.2, 0.2, dyn.n)
    dq = rng.uniform(-1, 1, dyn.n)
    b0, b1 = plain.evaluate(dyn.compute(q, dq)), sq.evaluate(dyn.compute(q, dq))
    assert b1.h[0] == pytest.approx(2.0 * np.tanh(b0.h[0] / 2.0))
    assert np.sign(b1.h[0]) == np.sign(b0.h[0]) and abs(b1.h[0]) < abs(b0.h[0])

    def h_along(t: float) -> float:
        return float(sq.evaluate(dyn.compute(q + t * dq, dq)).h[0])

    e = 1e-4
    d1 = (h_along(e) - h_along(-e)) / (2 * e)
    d2 = (h_along(e) - 2 * h_along(0.0) + h_along(-e)) / e**2
    assert float(b1.grad[0] @ dq) == pytest.approx(d1, rel=1e-5, abs=1e-7)
    assert float(b1.curvature[0]) == pytest.approx(d2, rel=1e-3, abs=1e-5)
    with pytest.raises(ValueError):
        SelfCollisionBarrier(sca, squash=-1.0)


def test_mass_weighted_null_damping_dissipates_without_task_acceleration(
        dyn: PinocchioDynamics, HOME: np.ndarray) -> None:
    from boundary_learn.control import PassiveDSLaw

    rng = np.random.default_rng(4)
    plain = PassiveDSLaw(LinearDS(np.array([0.3, 0.1, 0.5]), 5.0), null_damping=0.0,
                         pinv_damping=0.0)
    law = PassiveDSLaw(LinearDS(np.array([0.3, 0.1, 0.5]), 5.0), null_damping=0.0,
                       pinv_damping=0.0, null_damping_rate=5.0)
    for _ in range(10):
        s = dyn.compute(HOME + rng.uniform(-0.3, 0.3, dyn.n), rng.uniform(-1, 1, dyn.n))
        d = law.compute(s).tau_ref - plain.compute(s).tau_ref  # the new term alone
        assert s.dq @ d <= 1e-12  # dissipative
        jmi = s.J @ s.mass_inverse
        lam = np.linalg.inv(jmi @ s.J.T)
        np.testing.assert_allclose(lam @ jmi @ d, 0.0, atol=1e-8)  # no task acceleration
        # q̈ = −k_N q̇ in the dynamically consistent nullspace: N q̇ with N = I − H⁻¹JᵀΛJ
        N = np.eye(dyn.n) - s.mass_inverse @ s.J.T @ lam @ s.J
        np.testing.assert_allclose(s.mass_inverse @ d, -5.0 * N @ s.dq, atol=1e-8)
    with pytest.raises(ValueError):
        PassiveDSLaw(LinearDS(np.zeros(3)), null_damping_rate=-1.0)

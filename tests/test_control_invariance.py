"""Forward invariance of the hard sets under the R-CBF-QP, with random initial states inside the
safe set and random bounded disturbances the controller does not know about.

* Toy: a 3-D double integrator (H = m·I, x = q, J = I) with box "joint limits" and a ball-shaped
  "self-collision" region in q (Γ = ‖q − c‖ − r), exact zero-order-hold integration.
* Real arms (each bundled profile: Panda, UR5): Pinocchio ABA as the plant at 1 kHz, joint limits
  (C1) and a random Tanh-MLP SCA stand-in (C2; not geometry-based, so its own Γ is the ground
  truth), the profile's torque limits.
"""

from __future__ import annotations

import numpy as np
import pytest
from control_arms import ROBOTS, arm

from boundary_learn.control import (
    RCBFQP,
    ControllerConfig,
    JointLimitBarrier,
    LinearDS,
    PassiveDSLaw,
    PinocchioDynamics,
    RobotState,
    SelfCollisionBarrier,
    TanhMLPSCA,
    TorqueLimits,
    build_controller,
)

P1 = 10.0  # smaller pole of the default gains k1 = 100, k2 = 20


class BallSCA:
    """Γ(q) = ‖q − c‖ − r (positive outside the ball)."""

    joint_names = ("x", "y", "z")
    n_joints = 3

    def __init__(self, c: np.ndarray, r: float) -> None:
        self.c, self.r = c, r

    def evaluate(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        e = q - self.c
        d = float(np.linalg.norm(e))
        u = e / d
        return d - self.r, u, (np.eye(3) - np.outer(u, u)) / d


def _toy_state(q: np.ndarray, dq: np.ndarray, m: float) -> RobotState:
    z3 = np.zeros(3)
    return RobotState(q=q, dq=dq, H=m * np.eye(3), nle=z3, G=z3, x=q.copy(), J=np.eye(3),
                      Minv=np.eye(3) / m, dJ=np.zeros((3, 3, 3)), Jdot=np.zeros((3, 3)),
                      Jddot=np.zeros((3, 3)))


def test_toy_double_integrator_never_leaves_hard_sets(rng: np.random.Generator) -> None:
    m, lim, c, r, dt = 1.5, 1.0, np.zeros(3), 0.3, 1e-3
    ball = BallSCA(c, r)
    worst_jl, worst_sca, levels = np.inf, np.inf, np.zeros(3, int)
    for _episode in range(10):
        while True:  # initial state inside the ECBF-safe set (h ≥ 0, ḣ + p₁h ≥ 0)
            q = rng.uniform(-0.9, 0.9, 3)
            dq = rng.uniform(-0.8, 0.8, 3)
            g = ball.evaluate(q)
            hj = np.concatenate((lim - q, q + lim)) - 0.05
            hjd = np.concatenate((-dq, dq))
            hs, hsd = g[0] - 0.05, float(g[1] @ dq)
            if hs > 0.05 and np.all(hj > 0.02) and np.all(hjd + P1 * hj > 0) and \
                    hsd + P1 * hs > 0:
                break
        # targets through the ball or beyond the box, so both constraints get pushed against
        x_star = -q * rng.uniform(0.8, 1.3) if rng.random() < 0.5 else rng.uniform(-1.6, 1.6, 3)
        law = PassiveDSLaw(LinearDS(x_star, 4.0), damping=(30.0, 30.0, 30.0), null_damping=0.0)
        qp = RCBFQP(law, [JointLimitBarrier(-np.full(3, lim), np.full(3, lim), eps=0.05),
                          SelfCollisionBarrier(ball, eps=0.05)],
                    TorqueLimits.symmetric([40.0] * 3), ControllerConfig())
        for k in range(1000):
            if k % 50 == 0:  # piecewise-constant unknown disturbance, |d_i| ≤ 2 N
                d = rng.uniform(-2.0, 2.0, 3)
            tau, diag = qp.step(_toy_state(q, dq, m))
            levels[diag.fallback_level] += 1
            a = (tau + d) / m
            q = q + dq * dt + 0.5 * a * dt * dt
            dq = dq + a * dt
            worst_jl = min(worst_jl, float(np.min(lim - np.abs(q))))
            worst_sca = min(worst_sca, float(np.linalg.norm(q - c) - r))
    assert worst_jl >= 0.0, worst_jl
    assert worst_sca >= 0.0, worst_sca
    assert levels[0] > 0.99 * levels.sum()
    assert worst_jl < 0.06 and worst_sca < 0.06  # the constraints were actually reached


@pytest.mark.parametrize("name", ROBOTS)
def test_arm_never_leaves_joint_limits_or_sca_set(name: str, rng: np.random.Generator) -> None:
    a = arm(name)
    dyn: PinocchioDynamics = a.dyn
    home, n = a.home, a.n
    lo = np.maximum(dyn.lower, home - 2.5)  # UR5 joints span ±2π: stay in one turn around home
    hi = np.minimum(dyn.upper, home + 2.5)
    sca = TanhMLPSCA.random(dyn.joint_names, seed=11, value_at=home, value=0.4)
    cfg = ControllerConfig(eps_sca=0.05)
    dt = 1e-3
    worst_jl, worst_sca = np.inf, np.inf
    n_boundary = 0
    for _episode in range(3):
        while True:
            q = np.clip(home + rng.uniform(-0.6, 0.6, n), dyn.lower + 0.15, dyn.upper - 0.15)
            dq = rng.uniform(-0.3, 0.3, n)
            v, g, _ = sca.evaluate(q)
            if v - 0.05 > 0.05 and float(g @ dq) + P1 * (v - 0.05) > 0:
                break
        x_star = rng.uniform([-0.7, -0.7, 0.0], [0.7, 0.7, 1.0])
        qp = build_controller(LinearDS(x_star, 6.0), lower=lo, upper=hi,
                              torque_limits=a.torque_limits(), config=cfg,
                              joint_names=dyn.joint_names, sca=sca, singularity=False)
        for k in range(1000):
            if k % 50 == 0:  # unknown disturbance torque H·a, |a_i| ≤ 2 rad/s²
                a_dist = rng.uniform(-2.0, 2.0, n)
            s = dyn.compute(q, dq)
            tau, diag = qp.step(s)
            assert np.all(np.abs(tau) <= qp.torque_limits.upper + 1e-12)
            ddq = dyn.forward_dynamics(q, dq, tau + s.H @ a_dist)
            dq = dq + dt * ddq
            q = q + dt * dq
            wj = float(np.min(np.minimum(q - lo, hi - q)))
            ws = float(sca.evaluate(q)[0])
            worst_jl, worst_sca = min(worst_jl, wj), min(worst_sca, ws)
            n_boundary += int(diag.active_constraints != [] and "torque_limits"
                              not in diag.active_constraints)
    assert worst_jl >= 0.0, worst_jl
    assert worst_sca >= 0.0, worst_sca
    assert n_boundary > 50  # constraints were active for a while, not a vacuous pass

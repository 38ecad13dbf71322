"""State, Pinocchio dynamics and the closed-form Jacobian derivatives (checked by finite
differences of Pinocchio's own Jacobian)."""

from __future__ import annotations

import numpy as np
import pytest
from control_arms import Arm

from boundary_learn.control import InvalidStateError, PinocchioDynamics, RobotState
from boundary_learn.control.kinematics import (
    kinematic_hessian,
    kinematic_hessian_contract,
    point_jacobian_derivatives,
    point_jacobian_rates,
)


def _rand_state(dyn: PinocchioDynamics, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    q = rng.uniform(dyn.lower + 0.1, dyn.upper - 0.1)
    return q, rng.uniform(-1.5, 1.5, dyn.n)


def test_model_matches_robot_profile(a: Arm) -> None:
    dyn = a.dyn
    assert dyn.n == a.robot.n_joints
    assert dyn.joint_names == tuple(a.robot.joint_names)
    assert dyn.ee_frame == a.profile.end_effector
    np.testing.assert_allclose(dyn.effort, a.limits.torque)  # URDF efforts = the profile's
    np.testing.assert_allclose(dyn.lower, a.robot.lower)
    np.testing.assert_allclose(dyn.upper, a.robot.upper)


def test_state_dynamics_consistent(dyn: PinocchioDynamics, rng: np.random.Generator) -> None:
    for _ in range(5):
        q, dq = _rand_state(dyn, rng)
        s = dyn.compute(q, dq)
        np.testing.assert_allclose(s.H, s.H.T, atol=1e-14)
        np.testing.assert_allclose(s.Minv @ s.H, np.eye(dyn.n), atol=1e-10)
        assert np.linalg.eigvalsh(s.H).min() > 0
        tau = rng.normal(size=dyn.n)
        ddq = dyn.forward_dynamics(q, dq, tau)
        np.testing.assert_allclose(s.Minv @ (tau - s.nle), ddq, atol=1e-9)
        np.testing.assert_allclose(dyn.compute(q, np.zeros(dyn.n)).nle, s.G, atol=1e-10)
        np.testing.assert_allclose(s.x, dyn.frame_position(q), atol=1e-12)


def test_jacobian_derivatives_by_finite_differences(
    dyn: PinocchioDynamics, rng: np.random.Generator
) -> None:
    def jac(q: np.ndarray) -> np.ndarray:
        return dyn.frame_jacobian(q)[:3]

    n = dyn.n
    for _ in range(4):
        q, dq = _rand_state(dyn, rng)
        s = dyn.compute(q, dq)
        assert s.Jw is not None and s.Jdot is not None and s.Jddot is not None
        assert s.dJ is None  # not formed per step; built on request
        dJ = s.kinematic_hessian()
        assert dJ is not None and s.dJ is dJ
        e = 1e-6
        dj_fd = np.stack([(jac(q + e * ei) - jac(q - e * ei)) / (2 * e) for ei in np.eye(n)])
        np.testing.assert_allclose(dJ, dj_fd, atol=1e-8)
        # symmetric second derivative of the position: ∂J[:, j]/∂q_i = ∂J[:, i]/∂q_j
        np.testing.assert_allclose(dJ, np.swapaxes(dJ, 0, 2), atol=1e-12)
        # the O(n) forms agree with the tensor ones
        B = rng.standard_normal((3, n))
        np.testing.assert_allclose(kinematic_hessian_contract(s.J, s.Jw, B),
                                   dJ.reshape(n, -1) @ B.reshape(-1), atol=1e-12)
        full = point_jacobian_derivatives(np.concatenate((s.J, s.Jw)), dq)
        assert full[1] is not None and full[2] is not None
        np.testing.assert_allclose(s.Jdot, full[1], atol=1e-12)
        np.testing.assert_allclose(s.Jddot, full[2], atol=1e-12)
        # numpy-only rates (no Pinocchio J̇) give the same J̇ and J̈
        jd, jdd = point_jacobian_rates(s.J, s.Jw, dq)
        np.testing.assert_allclose(jd, s.Jdot, atol=1e-12)
        np.testing.assert_allclose(jdd, s.Jddot, atol=1e-12)
        np.testing.assert_allclose(s.Jdot, (jac(q + e * dq) - jac(q - e * dq)) / (2 * e), atol=1e-8)
        h = 1e-4
        jdd_fd = (jac(q + h * dq) - 2 * jac(q) + jac(q - h * dq)) / h**2
        np.testing.assert_allclose(s.Jddot, jdd_fd, atol=2e-6)


def test_batched_kinematic_hessian_matches_single(a: Arm) -> None:
    dyn, n = a.dyn, a.n
    q = a.home + np.array([0.3, -0.5, 0.2, 0.3, 0.4, 0.2, -0.3])[:n]
    J6 = dyn.frame_jacobian(q)
    single = point_jacobian_derivatives(J6)[0]
    batched = kinematic_hessian(np.stack([J6, 2 * J6]))
    np.testing.assert_allclose(batched[0], single)
    assert batched.shape == (2, n, 3, n)


def _toy_state(**over: object) -> RobotState:
    kw: dict[str, object] = dict(
        q=np.zeros(3), dq=np.zeros(3), H=np.eye(3), nle=np.zeros(3), G=np.zeros(3),
        x=np.zeros(3), J=np.eye(3),
    )
    kw.update(over)
    return RobotState(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "field, value",
    [
        ("q", np.array([0.0, np.nan, 0.0])),
        ("dq", np.array([0.0, np.inf, 0.0])),
        ("H", np.full((3, 3), np.nan)),
        ("dq", np.zeros(4)),
        ("J", np.zeros((3, 4))),
        ("H", np.zeros((2, 2))),
        ("q", np.zeros((3, 1))),
    ],
)
def test_state_validation_raises_value_error(field: str, value: np.ndarray) -> None:
    with pytest.raises(ValueError, match=field if field != "q" else "q"):
        _toy_state(**{field: value}).validate()
    assert issubclass(InvalidStateError, ValueError)


def test_pinocchio_compute_rejects_bad_input(dyn: PinocchioDynamics) -> None:
    n = dyn.n
    with pytest.raises(ValueError, match="NaN"):
        dyn.compute(np.full(n, np.nan), np.zeros(n))
    with pytest.raises(ValueError, match="shape"):
        dyn.compute(np.zeros(n - 1), np.zeros(n))
    with pytest.raises(ValueError, match="shape"):
        dyn.compute(np.zeros(n), np.zeros((n, 1)))


def test_state_rejects_non_arrays_and_copies_inputs(a: Arm) -> None:
    dyn, n = a.dyn, a.n
    with pytest.raises(ValueError, match="numpy array"):
        _toy_state(H=[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]).validate()
    with pytest.raises(ValueError, match="numeric"):
        dyn.compute(["a"] * n, np.zeros(n))
    q = a.home.copy()
    s = dyn.compute(q, np.zeros(n))
    q += 1.0  # the caller's buffer may be reused in place
    assert s.q[0] == a.home[0]

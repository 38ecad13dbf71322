"""DS, damping basis, passive law and its energy balance (storage S non-increasing)."""

from __future__ import annotations

import numpy as np
import pytest
from control_arms import Arm

from boundary_learn.control import (
    DampingBasis,
    LinearDS,
    PassiveDSLaw,
    PinocchioDynamics,
    damping_matrix,
    householder_basis,
)

AXES = [s * e for e in np.eye(3) for s in (1.0, -1.0)]


def _check_basis(V: np.ndarray, f: np.ndarray) -> None:
    assert np.isfinite(V).all()
    np.testing.assert_allclose(V.T @ V, np.eye(V.shape[0]), atol=1e-12)
    u = f / np.abs(f).max()
    np.testing.assert_allclose(V[:, 0], u / np.linalg.norm(u), atol=1e-12)


@pytest.mark.parametrize("f", [*AXES, np.array([1e-300, 0.0, 0.0]), np.array([0.0, 1e-12, -3.0])])
def test_householder_basis_along_axes_and_tiny(f: np.ndarray) -> None:
    _check_basis(householder_basis(f), f)


def test_householder_basis_random_and_other_dimensions(rng: np.random.Generator) -> None:
    for d in (2, 3, 6):
        for _ in range(50):
            f = rng.normal(size=d) * 10.0 ** rng.uniform(-8, 3)
            _check_basis(householder_basis(f), f)
    with pytest.raises(ValueError):
        householder_basis(np.zeros(3))


def test_damping_basis_is_continuous_and_keeps_last_at_zero(rng: np.random.Generator) -> None:
    b = DampingBasis(3)
    # a smooth path of f through every axis direction and across coordinate planes
    t = np.linspace(0, 4 * np.pi, 4001)
    path = np.stack([np.cos(t), np.sin(t) * np.cos(0.5 * t), np.sin(t) * np.sin(0.5 * t)], 1)
    for f in np.vstack([path, AXES, -path[::7]]):
        _check_basis(b.update(f), f)
    # continuity along the smooth path: consecutive bases differ by O(step)
    b.reset()
    Vs = np.stack([b.update(f).copy() for f in path])
    jumps = np.abs(np.diff(Vs, axis=0)).max()
    assert jumps < 0.02, jumps
    # f → 0: the last basis is kept (no NaN)
    last = b.update(np.array([0.3, -0.2, 0.1])).copy()
    for scale in (1e-7, 1e-12, 0.0):
        V = b.update(scale * np.array([-1.0, 2.0, 0.5]))
        np.testing.assert_array_equal(V, last)
    # a fresh basis at f = 0 is the identity, not NaN
    np.testing.assert_array_equal(DampingBasis(3).update(np.zeros(3)), np.eye(3))


def test_damping_matrix_symmetric_psd_with_f_eigenvector(rng: np.random.Generator) -> None:
    for _ in range(100):
        f = rng.normal(size=3)
        lam = rng.uniform(0, 200, 3)
        D = damping_matrix(householder_basis(f), lam)
        np.testing.assert_allclose(D, D.T, atol=0)
        assert np.linalg.eigvalsh(D).min() >= -1e-10
        np.testing.assert_allclose(D @ f, lam[0] * f, atol=1e-9 * (1 + lam.max()))
    for f in AXES:
        D = damping_matrix(householder_basis(f), np.array([100.0, 10.0, 5.0]))
        np.testing.assert_allclose(D @ f, 100.0 * f, atol=1e-12)


def test_linear_ds_is_conservative() -> None:
    ds = LinearDS([0.1, 0.2, 0.3], np.diag([10.0, 20.0, 30.0]))
    x = np.array([0.5, -0.1, 0.4])
    e = 1e-6
    grad = np.array([(ds.potential(x + e * u) - ds.potential(x - e * u)) / (2 * e)
                     for u in np.eye(3)])
    np.testing.assert_allclose(ds.f(x), -grad, atol=1e-8)
    np.testing.assert_allclose(LinearDS.paper([0, 0, 0.3]).K, 50 * np.eye(3))
    with pytest.raises(ValueError):
        LinearDS([0, 0, 0], -1.0)


@pytest.mark.parametrize("lambdas", [(80.0, 80.0, 80.0), (120.0, 40.0, 20.0)])
def test_passive_law_structure(dyn: PinocchioDynamics, lambdas: tuple[float, ...],
                               rng: np.random.Generator) -> None:
    law = PassiveDSLaw(LinearDS([0.4, 0.1, 0.5], 5.0), damping=lambdas, pinv_damping=0.0)
    for _ in range(5):
        q = rng.uniform(dyn.lower + 0.2, dyn.upper - 0.2)
        s = dyn.compute(q, rng.normal(size=dyn.n))
        cmd = law.compute(s)
        np.testing.assert_allclose(cmd.D @ cmd.f, lambdas[0] * cmd.f, atol=1e-9)
        np.testing.assert_allclose(cmd.F, -cmd.D @ (s.J @ s.dq - cmd.f), atol=1e-10)
        # the nullspace term produces no task force and only dissipates
        np.testing.assert_allclose(cmd.Jpinv_T @ cmd.tau_null, 0.0, atol=1e-9)
        assert s.dq @ cmd.tau_null <= 1e-12
        np.testing.assert_allclose(cmd.tau_ref, s.G + s.J.T @ cmd.F + cmd.tau_null, atol=1e-12)
        np.testing.assert_allclose(cmd.Jpinv_T @ s.J.T, np.eye(3), atol=1e-9)


def test_nominal_law_storage_decreases_on_arm(a: Arm) -> None:
    """S = ½q̇ᵀHq̇ + λ₁P(x) is non-increasing under τ_ref without τ_ext (remark 1)."""
    dyn = a.dyn
    law = PassiveDSLaw(LinearDS(a.x_home() + np.array([0.14, -0.2, -0.04]), 4.0),
                       damping=(60.0, 60.0, 60.0))
    q = a.home.copy()
    dq = np.zeros(a.n)
    dt = 2e-4
    s = dyn.compute(q, dq)
    S = [law.storage(s)]
    for _ in range(1500):  # 0.3 s
        tau = law.compute(s).tau_ref
        dq = dq + dt * dyn.forward_dynamics(q, dq, tau)
        q = q + dt * dq
        s = dyn.compute(q, dq)
        S.append(law.storage(s))
    S_arr = np.asarray(S)
    assert S_arr[-1] < 0.8 * S_arr[0]
    # discrete-time integration error only: increments never exceed a tiny fraction of S(0)
    assert np.diff(S_arr).max() <= 1e-4 * S_arr[0]

"""Every barrier: sign convention, h ≥ 0 inside the safe set, gradient by finite differences, and
the ECBF row G τ ≤ h equal to ḧ + k₁h + k₂ḣ ≥ 0 with ḧ from finite differences of the true h
along q(t) = q + q̇t + ½q̈t², q̈ = H⁻¹(τ − nle). Also the analytic evaluators' derivatives."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from control_arms import Arm

from boundary_learn.control import (
    Barrier,
    ExternalCollisionBarrier,
    JointLimitBarrier,
    PinocchioDynamics,
    SelfCollisionBarrier,
    SingularityBarrier,
    SphereJSDF,
    TanhMLPSCA,
    manipulability,
)

#: a configuration with the arm stretched out (position Jacobian rank-deficient: MI < 0.03 m³)
STRETCHED = {"panda": [0.0, 0.0, 0.0, -0.0698, 0.0, 0.1, 0.0],
             "ur5": [0.0, -1.5708, 0.0, -1.5708, 0.0, 0.0]}


class BallSCA:
    """Γ(q) = ‖q − c‖ − r in joint space (positive outside the ball)."""

    def __init__(self, c: np.ndarray, r: float, names: tuple[str, ...]) -> None:
        self.c, self.r, self.joint_names, self.n_joints = c, r, names, len(names)

    def evaluate(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        e = q - self.c
        d = float(np.linalg.norm(e))
        u = e / d
        return d - self.r, u, (np.eye(len(q)) - np.outer(u, u)) / d


@pytest.fixture(scope="module")
def sca(a: Arm) -> TanhMLPSCA:
    return TanhMLPSCA.random(a.dyn.joint_names, seed=3, value_at=a.home, value=0.5)


@pytest.fixture(scope="module")
def jsdf(a: Arm) -> SphereJSDF:
    off = np.random.default_rng(7).uniform(-0.04, 0.04, (len(a.profile.sphere_links), 3))
    return a.jsdf(radii=0.06, offsets=off)


def _fd_grad(fun: Callable[[np.ndarray], np.ndarray], q: np.ndarray, e: float = 1e-6) -> np.ndarray:
    return np.stack([(fun(q + e * u) - fun(q - e * u)) / (2 * e) for u in np.eye(len(q))], -1)


def test_tanh_mlp_sca_derivatives(a: Arm, sca: TanhMLPSCA, rng: np.random.Generator) -> None:
    n = a.n
    for _ in range(5):
        q = rng.uniform(-2.5, 2.5, n)
        v, g, H = sca.evaluate(q)
        np.testing.assert_allclose(g, _fd_grad(lambda x: np.array(sca.evaluate(x)[0]), q),
                                   atol=1e-8)
        np.testing.assert_allclose(H, _fd_grad(lambda x: sca.evaluate(x)[1], q), atol=1e-7)
        np.testing.assert_allclose(H, H.T, atol=1e-14)
    np.testing.assert_allclose(sca.evaluate(a.home)[0], 0.5)
    Q = rng.uniform(-2, 2, (4, n))
    V, G, HH = sca.evaluate(Q)
    assert V.shape == (4,) and G.shape == (4, n) and HH.shape == (4, n, n)
    for i in range(4):
        v, g, H = sca.evaluate(Q[i])
        np.testing.assert_allclose([V[i]], [v], atol=1e-14)
        np.testing.assert_allclose(HH[i], H, atol=1e-14)


def test_sphere_jsdf_values_and_derivatives(a: Arm, jsdf: SphereJSDF,
                                            rng: np.random.Generator) -> None:
    n, L = a.n, len(a.profile.sphere_links)
    assert jsdf.link_names == tuple(a.profile.sphere_links)
    for _ in range(4):
        q = rng.uniform(-2.0, 2.0, n)
        x = rng.uniform([-0.5, -0.5, 0.0], [0.7, 0.5, 1.0])
        v, g, H = jsdf.evaluate(q, x)
        np.testing.assert_allclose(v, np.linalg.norm(jsdf.centres(q) - x, axis=1) - 0.06,
                                   atol=1e-12)
        np.testing.assert_allclose(g, _fd_grad(lambda y, x=x: jsdf.evaluate(y, x)[0], q),
                                   atol=1e-8)
        np.testing.assert_allclose(H, _fd_grad(lambda y, x=x: jsdf.evaluate(y, x)[1], q),
                                   atol=1e-7)
        assert np.all(g[0, 1:] == 0)  # the first body moves with the first joint only
        # the directional curvature (Pinocchio's classical acceleration) = q̇ᵀ∇²Γq̇ (Hessian)
        dq = rng.uniform(-1.5, 1.5, n)
        vd, gd, cd = jsdf.evaluate_directional(q, dq, x)
        np.testing.assert_allclose(vd, v, atol=1e-14)
        np.testing.assert_allclose(gd, g, atol=1e-14)
        np.testing.assert_allclose(cd, np.einsum("lij,i,j->l", H, dq, dq), atol=1e-10)
    Q, X = rng.uniform(-2, 2, (3, n)), rng.uniform(-0.5, 0.5, (3, 3))
    V, G, HH = jsdf.evaluate(Q, X)
    assert V.shape == (3, L) and G.shape == (3, L, n) and HH.shape == (3, L, n, n)
    np.testing.assert_allclose(HH[1], jsdf.evaluate(Q[1], X[1])[2])
    vk, gk, ck = jsdf.evaluate_directional(Q[0], dq, X)
    assert vk.shape == (3, L) and gk.shape == (3, L, n) and ck.shape == (3, L)
    np.testing.assert_allclose(vk[2], jsdf.evaluate(Q[0], X[2])[0], atol=1e-14)


def _barriers(dyn: PinocchioDynamics, sca: TanhMLPSCA, jsdf: SphereJSDF) -> dict[str, tuple[
        Barrier, Callable[[np.ndarray], np.ndarray]]]:
    jl = JointLimitBarrier(dyn.lower, dyn.upper, eps=0.05, k1=80.0, k2=18.0)
    sc = SelfCollisionBarrier(sca, eps=0.1, k1=50.0, k2=15.0, joint_names=dyn.joint_names)
    obst = [([0.4, -0.2, 0.5], 0.05), ([0.1, 0.3, 0.6], 0.1)]
    links = [jsdf.link_names[i] for i in (1, 3, -1)]
    ec = ExternalCollisionBarrier(jsdf, obst, links=links, eps=0.02, k1=120.0, k2=25.0,
                                  slack_weight=[1.0, 2.0, 3.0])
    idx = [jsdf.link_names.index(n) for n in links]

    def ec_true(q: np.ndarray) -> np.ndarray:
        return np.concatenate([jsdf.evaluate(q, np.array(c))[0][idx] - r - 0.02 for c, r in obst])

    sa = SingularityBarrier(eps=0.03, k1=100.0, k2=20.0)
    return {
        "joint_limits": (jl, jl.values),
        "self_collision": (sc, lambda q: np.array([sca.evaluate(q)[0] - 0.1])),
        "external_collision": (ec, ec_true),
        "singularity": (sa, lambda q: np.array([manipulability(dyn.frame_jacobian(q)[:3])
                                                - 0.03])),
    }


@pytest.mark.parametrize("which", ["joint_limits", "self_collision", "external_collision",
                                   "singularity"])
def test_ecbf_rows_match_finite_differences(which: str, dyn: PinocchioDynamics, sca: TanhMLPSCA,
                                            jsdf: SphereJSDF, rng: np.random.Generator) -> None:
    barrier, truth = _barriers(dyn, sca, jsdf)[which]
    n = dyn.n
    for _ in range(4):
        q = rng.uniform(dyn.lower + 0.2, dyn.upper - 0.2)
        dq = rng.uniform(-1.0, 1.0, n)
        s = dyn.compute(q, dq)
        bv = barrier.evaluate(s)
        np.testing.assert_allclose(bv.h, truth(q), atol=1e-12)
        np.testing.assert_allclose(bv.grad, _fd_grad(truth, q), atol=1e-7)
        con = barrier.compute_qp_inequalities(s)
        assert con.G.shape == (barrier.n_rows, n) and con.h.shape == (barrier.n_rows,)
        assert con.soft == (which in ("external_collision", "singularity"))
        tau = rng.uniform(-20, 20, n)
        ddq = s.Minv @ (tau - s.nle)
        e = 1e-4

        def h_t(t: float, q: np.ndarray = q, dq: np.ndarray = dq, ddq: np.ndarray = ddq
                ) -> np.ndarray:
            return truth(q + dq * t + 0.5 * ddq * t * t)

        hdot = (h_t(1e-6) - h_t(-1e-6)) / 2e-6
        hddot = (h_t(e) - 2 * h_t(0.0) + h_t(-e)) / e**2
        margin = hddot + barrier.k1 * bv.h + barrier.k2 * hdot  # ECBF: ≥ 0
        np.testing.assert_allclose(con.hdot, hdot, atol=1e-6)
        np.testing.assert_allclose(con.G @ tau - con.h, -margin,
                                   atol=1e-4 * (1 + np.abs(margin).max()))


def test_joint_limits_sign_convention(a: Arm, rng: np.random.Generator) -> None:
    dyn, n = a.dyn, a.n
    jl = JointLimitBarrier(dyn.lower, dyn.upper, eps=0.05, joint_names=dyn.joint_names)
    j0 = dyn.joint_names[0]
    assert jl.row_names[0] == f"{j0}:upper" and jl.row_names[n] == f"{j0}:lower"
    for _ in range(50):
        q = rng.uniform(dyn.lower + 0.05, dyn.upper - 0.05)
        assert np.all(jl.values(q) >= 0)
    q = a.home.copy()
    q[3] = dyn.upper[3] + 0.01  # beyond the upper limit of joint 4
    h = jl.values(q)
    assert h[3] < 0 and np.all(np.delete(h, 3) > 0)
    q = a.home.copy()
    q[5] = dyn.lower[5] + 0.02  # inside the limit but within the margin
    assert jl.values(q)[n + 5] < 0


def test_joint_limits_skip_infinite_limits() -> None:
    """A continuous joint (limits ±inf) has no row; the finite ones keep theirs."""
    lo, hi = np.array([-1.0, -np.inf, -2.0]), np.array([1.0, np.inf, 0.5])
    jl = JointLimitBarrier(lo, hi, eps=0.1, joint_names=("a", "b", "c"))
    assert jl.row_names == ("a:upper", "c:upper", "a:lower", "c:lower")
    np.testing.assert_allclose(jl.values(np.array([0.2, 50.0, -1.0])),
                               [1.0 - 0.2 - 0.1, 0.5 + 1.0 - 0.1, 0.2 + 1.0 - 0.1,
                                -1.0 + 2.0 - 0.1])
    with pytest.raises(ValueError, match="NaN"):
        JointLimitBarrier(np.array([np.nan]), np.array([1.0]))


def test_self_collision_sign_convention(a: Arm) -> None:
    dyn, n, e0 = a.dyn, a.n, np.eye(a.n)[0]
    ball = BallSCA(a.home, 0.3, dyn.joint_names)
    b = SelfCollisionBarrier(ball, eps=0.05)  # a Hessian-only back-end, adapted
    out = dyn.compute(a.home + 0.5 * e0, np.zeros(n))
    inside = dyn.compute(a.home + 0.1 * e0, np.zeros(n))
    assert b.evaluate(out).h[0] == pytest.approx(0.5 - 0.3 - 0.05)
    assert b.evaluate(inside).h[0] < 0
    with pytest.raises(ValueError, match="joint order"):
        SelfCollisionBarrier(ball, joint_names=tuple(reversed(dyn.joint_names)))


def test_external_collision_sign_convention(a: Arm, jsdf: SphereJSDF) -> None:
    dyn, L = a.dyn, len(jsdf.link_names)
    s = dyn.compute(a.home, np.zeros(a.n))
    far = ExternalCollisionBarrier(jsdf, [([3.0, 3.0, 3.0], 0.2)], eps=0.02)
    assert np.all(far.evaluate(s).h > 0)
    i = L - 2
    c = jsdf.centres(a.home)[i]  # obstacle centred on link i's sphere
    near = ExternalCollisionBarrier(jsdf, [(c, 0.05)], eps=0.02)
    h = near.evaluate(s).h
    assert h[i] == pytest.approx(-0.06 - 0.05 - 0.02)
    assert near.row_names[i] == f"obstacle0:{jsdf.link_names[i]}"
    # obstacle count change resizes the rows; no obstacles → no rows
    near.set_obstacles([(c, 0.05), ([1.0, 0.0, 0.0], 0.1), ([0.0, 1.0, 0.0], 0.1)])
    assert near.compute_qp_inequalities(s).n_rows == 3 * L
    near.set_obstacles([])
    assert near.compute_qp_inequalities(s).n_rows == 0
    with pytest.raises(ValueError):
        ExternalCollisionBarrier(jsdf, [], links=["no_such_link"])


def test_singularity_sign_convention_and_time_difference(a: Arm) -> None:
    dyn, n = a.dyn, a.n
    b = SingularityBarrier(eps=0.03)
    s = dyn.compute(a.home, np.zeros(n))
    J = s.J
    assert b.evaluate(s).h[0] == pytest.approx(np.prod(np.linalg.svd(J)[1]) - 0.03)
    assert b.evaluate(s).h[0] > 0
    straight = np.array(STRETCHED[a.name])  # arm stretched out
    assert b.evaluate(dyn.compute(straight, np.zeros(n))).h[0] < 0
    # the paper's time difference of ∇MI approaches the exact curvature
    td = SingularityBarrier(eps=0.03, curvature="time_difference", dt=1e-4)
    rng = np.random.default_rng(5)
    q0 = a.home + rng.uniform(-0.3, 0.3, n)
    dq = rng.uniform(-0.8, 0.8, n)
    assert td.evaluate(dyn.compute(q0 - 1e-4 * dq, dq)).curvature[0] == 0.0  # no history yet
    approx = td.evaluate(dyn.compute(q0, dq)).curvature[0]
    exact = b.evaluate(dyn.compute(q0, dq)).curvature[0]
    assert approx == pytest.approx(exact, rel=1e-3, abs=1e-6)
    td.reset()
    assert td.evaluate(dyn.compute(q0, dq)).curvature[0] == 0.0

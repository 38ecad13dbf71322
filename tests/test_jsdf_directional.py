"""JSDFModel.evaluate_directional: (Γ, ∂Γ/∂q, q̇ᵀ∂²Γ/∂q²q̇) at one q without n×n Hessians.

Checked against the batched ``evaluate`` (value, gradient and the Hessian contracted with dq),
against a finite-difference second derivative of t ↦ Γ(q + t dq), for the shipped structured and
monolithic models and for a random structured model on a hand-made tree (prismatic, locked and
fixed joints, branches, a non-topological joint order, networks of different widths, a linear
network and a partly switched-off far-field base)."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_same_in_threads

from boundary_learn import load_model
from boundary_learn.export.jsdf import JSDFModel, StructuredJSDF
from boundary_learn.export.tanh_core import MLPWeights
from boundary_learn.robot.kinematics import FIXED, PRISMATIC, REVOLUTE, KinematicTree

MODELS = Path(__file__).resolve().parents[1] / "models"
N_CONFIGS = 20


def _rotation(rng: np.random.Generator) -> np.ndarray:
    qr, r = np.linalg.qr(rng.standard_normal((3, 3)))
    qr = qr * np.sign(np.diag(r))
    return qr * np.linalg.det(qr)


def _transform(rng: np.random.Generator, scale: float = 0.15) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _rotation(rng)
    t[:3, 3] = rng.uniform(-scale, scale, 3)
    return t


def _net(rng: np.random.Generator, widths: list[int]) -> MLPWeights:
    ws = tuple(rng.standard_normal((b, a)) * (1.5 / np.sqrt(a))
               for a, b in itertools.pairwise(widths))
    bs = tuple(rng.standard_normal(b) * 0.3 for b in widths[1:])
    return MLPWeights(ws, bs)


def _toy_model() -> StructuredJSDF:
    """Tree: base ─ l1 (rev q2) ─ l2 (pri q0) ─ l3 (fixed) ─ l4 (rev q4) ─ tool (fixed)
                          └─ b1 (rev, locked at 0.4) ─ b2 (rev q1) ─ b3 (pri q3)."""
    rng = np.random.default_rng(7)
    names = ("base", "l1", "l2", "l3", "l4", "b1", "b2", "b3", "tool")
    parent = np.array([-1, 0, 1, 2, 3, 1, 5, 6, 4])
    jtype = np.array([FIXED, REVOLUTE, PRISMATIC, FIXED, REVOLUTE, REVOLUTE, REVOLUTE,
                      PRISMATIC, FIXED])
    q_index = np.array([-1, 2, 0, -1, 4, -1, 1, 3, -1])
    offset = np.zeros(9)
    offset[5] = 0.4
    axis = rng.standard_normal((9, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    origin = np.stack([_transform(rng) for _ in names])
    tree = KinematicTree(
        link_names=names, parent=parent, joint_names=tuple(f"j_{n}" for n in names),
        joint_type=jtype, origin=origin, axis=axis, q_index=q_index, offset=offset,
        mimic_index=np.full(9, -1), mimic_multiplier=np.zeros(9))
    links = ["base", "l2", "l3", "tool", "b1", "b3", "l4"]
    widths = [[3, 16, 16, 1], [3, 16, 16, 1], [3, 12, 1], [3, 16, 16, 1], [3, 1], [3, 12, 1],
              [3, 16, 16, 1]]
    nets = [_net(rng, w) for w in widths]
    base = np.column_stack([rng.uniform(-0.05, 0.05, (7, 3)), np.full(7, 0.05),
                            rng.uniform(0.03, 0.1, 7)])
    base[[1, 4], 3] = 0.0  # far-field base off on two links
    n = 5
    meta = {
        "kind": "jsdf", "form": "structured", "link_names": links, "metrics": {},
        "robot": {"name": "toy", "urdf_sha256": "0" * 64,
                  "joint_names": [f"q{j}" for j in range(n)],
                  "lower": [-0.3, -2.5, -2.5, -0.2, -2.5], "upper": [0.3, 2.5, 2.5, 0.2, 2.5]},
    }
    return StructuredJSDF(meta, tree, nets, base=base)


@pytest.fixture(scope="module", params=["structured", "monolithic", "toy"])
def model(request) -> JSDFModel:
    if request.param == "toy":
        return _toy_model()
    path = MODELS / ("panda_jsdf.npz" if request.param == "structured"
                     else "panda_jsdf_monolithic.npz")
    if not path.exists():
        pytest.skip(f"{path.name} not shipped")
    m = load_model(path)
    assert m.form == request.param
    return m


def _samples(m: JSDFModel, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(N_CONFIGS):
        q = rng.uniform(m.lower, m.upper)
        dq = rng.standard_normal(m.n_joints) * rng.uniform(0.1, 2.0)
        x = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.2], size=(3, 3))
        yield q, dq, x


def test_matches_evaluate_single_point(model):
    for q, dq, xs in _samples(model, 1):
        x = xs[0]
        v, g, h = model.evaluate(q, x)
        vd, gd, cd = model.evaluate_directional(q, dq, x)
        assert vd.shape == (model.n_links,) and cd.shape == (model.n_links,)
        assert gd.shape == (model.n_links, model.n_joints)
        c = np.einsum("lij,i,j->l", h, dq, dq)
        np.testing.assert_allclose(vd, v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(gd, g, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cd, c, rtol=1e-11, atol=1e-11 * max(1.0, np.abs(c).max()))


def test_matches_evaluate_several_points(model):
    for it, (q, dq, x) in enumerate(_samples(model, 2)):
        k = len(x)
        v, g, h = model.evaluate(np.broadcast_to(q, (k, model.n_joints)), x)
        vd, gd, cd = model.evaluate_directional(q, dq, x)
        assert vd.shape == (k, model.n_links) and cd.shape == (k, model.n_links)
        assert gd.shape == (k, model.n_links, model.n_joints)
        c = np.einsum("klij,i,j->kl", h, dq, dq)
        np.testing.assert_allclose(vd, v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(gd, g, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cd, c, rtol=1e-11, atol=1e-11 * max(1.0, np.abs(c).max()))
        # Each point alone gives the same rows; (1, 3) keeps the batch axis.
        for j in range(k if it < 2 else 0):
            vj, gj, cj = model.evaluate_directional(q, dq, x[j])
            np.testing.assert_allclose(vj, vd[j], rtol=1e-13, atol=1e-14)
            np.testing.assert_allclose(gj, gd[j], rtol=1e-13, atol=1e-14)
            np.testing.assert_allclose(cj, cd[j], rtol=1e-12, atol=1e-13)
        v1, g1, c1 = model.evaluate_directional(q, dq, x[:1])
        assert v1.shape == c1.shape == (1, model.n_links)
        assert g1.shape == (1, model.n_links, model.n_joints)


def test_curvature_is_second_derivative_along_dq(model):
    """c = d²/dt² Γ(q + t dq) (5-point stencil on unit dq, h = 2e-4: error ~h⁴ + ε/h²)."""
    h = 2e-4
    for q, dq, x in list(_samples(model, 3))[:5]:
        dq = dq / np.linalg.norm(dq)
        _, gd, cd = model.evaluate_directional(q, dq, x)
        f = [model.evaluate_directional(q + s * h * dq, dq, x)[0] for s in (-2, -1, 0, 1, 2)]
        fd2 = (-f[0] + 16 * f[1] - 30 * f[2] + 16 * f[3] - f[4]) / (12 * h * h)
        np.testing.assert_allclose(cd, fd2, rtol=1e-5, atol=1e-6)
        fd1 = (-f[4] + 8 * f[3] - 8 * f[1] + f[0]) / (12 * h)  # and Γ̇ = ∂Γ/∂q · dq
        np.testing.assert_allclose(gd @ dq, fd1, rtol=1e-6, atol=1e-8)


def test_results_are_fresh_arrays_and_zero_points(model):
    rng = np.random.default_rng(4)
    q, dq = rng.uniform(model.lower, model.upper), rng.standard_normal(model.n_joints)
    a = model.evaluate_directional(q, dq, np.array([0.3, 0.1, 0.5]))
    keep = [np.copy(t) for t in a]
    model.evaluate_directional(q * 0.5, -dq, np.array([-0.2, 0.4, 0.3]))
    for t, t0 in zip(a, keep, strict=True):
        np.testing.assert_array_equal(t, t0)
    v, g, c = model.evaluate_directional(q, dq, np.zeros((0, 3)))
    assert v.shape == (0, model.n_links) and g.shape == (0, model.n_links, model.n_joints)
    assert c.shape == (0, model.n_links)
    # Integer / list inputs are converted.
    v2, _, _ = model.evaluate_directional(list(q), np.zeros(model.n_joints, int), [0, 0, 1])
    np.testing.assert_allclose(v2, model.evaluate(q, np.array([0.0, 0.0, 1.0]))[0], atol=1e-12)


@pytest.mark.parametrize("which", ["structured", "toy"])
def test_threads_do_not_share_scratch(which: str) -> None:
    # only the structured kernel keeps (per-thread) scratch arrays
    model = _toy_model() if which == "toy" else load_model(MODELS / "panda_jsdf.npz")
    rng = np.random.default_rng(5)
    cases = [(rng.uniform(model.lower, model.upper), rng.standard_normal(model.n_joints),
              rng.uniform(-0.5, 0.5, 3)) for _ in range(6)]
    assert_same_in_threads(model.evaluate_directional, cases, repeats=5)


def test_bad_inputs(model):
    n = model.n_joints
    q, dq, x = np.zeros(n), np.ones(n), np.array([0.3, 0.0, 0.4])
    with pytest.raises(ValueError, match=rf"q must have shape \({n},\)"):
        model.evaluate_directional(np.zeros(n - 1), dq, x)
    with pytest.raises(ValueError, match=rf"q must have shape \({n},\)"):
        model.evaluate_directional(np.zeros((2, n)), dq, x)
    with pytest.raises(ValueError, match=rf"dq must have shape \({n},\)"):
        model.evaluate_directional(q, np.zeros(n + 1), x)
    for bad in (np.zeros(2), np.zeros((2, 4)), np.zeros((2, 3, 3)), np.float64(1.0)):
        with pytest.raises(ValueError, match=r"x must have shape \(3,\) or \(K, 3\)"):
            model.evaluate_directional(q, dq, bad)
    with np.errstate(all="ignore"):
        for name, args in (("q", (np.full(n, np.nan), dq, x)),
                           ("dq", (q, np.where(np.arange(n) == 1, np.inf, 0.0), x)),
                           ("x", (q, dq, np.array([[0.0, 0.0, 0.0], [0.0, -np.inf, 0.0]])))):
            with pytest.raises(ValueError, match=f"{name} contains NaN or inf"):
                model.evaluate_directional(*args)
        # q·dq cannot hide an inf (inf·0 = NaN).
        with pytest.raises(ValueError, match="q contains NaN or inf"):
            model.evaluate_directional(np.where(np.arange(n) == 0, np.inf, 0.0), np.zeros(n), x)
    # Finite entries whose q·dq overflows are not mistaken for NaN/inf.
    with np.errstate(all="ignore"):
        v, _, _ = model.evaluate_directional(model.upper, np.full(n, 1e308), x)
    assert v.shape == (model.n_links,) and np.isfinite(v).all()


def test_toy_tree_is_exercised():
    """The toy model really has several network groups, prismatic joints and a permuted order."""
    m = _toy_model()
    dk = m._dk
    assert len(dk.groups) == 3 and dk.has_pri and not dk.identity and dk.has_offset is False
    assert dk.has_base and not dk.base_all


def test_external_collision_barrier_fast_path_matches_hessian_path(panda) -> None:
    from boundary_learn.control import PinocchioDynamics
    from boundary_learn.control.constraints.external_collision import ExternalCollisionBarrier

    model = load_model(MODELS / "panda_jsdf_compact.npz")

    class HessianOnly:  # the same model without evaluate_directional
        link_names = model.link_names
        evaluate = staticmethod(model.evaluate)

    dyn = PinocchioDynamics.from_robot(panda)  # the shipped models are Panda models
    obstacles = [([0.45, -0.15, 0.45], 0.05), ([0.1, 0.4, 0.6], 0.1)]
    links = ["panda_link3", "panda_link6", "panda_hand"]
    for sel in (None, links):
        fast = ExternalCollisionBarrier(model, obstacles, links=sel)
        slow = ExternalCollisionBarrier(HessianOnly(), obstacles, links=sel)
        # the model's own kernel (unchecked fast path) vs the adapter from the Hessian
        assert fast._unchecked and getattr(fast._directional, "__self__", None) is model
        assert getattr(slow._directional, "__self__", None) is not slow.jsdf
        rng = np.random.default_rng(6)
        for _ in range(4):
            s = dyn.compute(rng.uniform(dyn.lower, dyn.upper), rng.uniform(-1.5, 1.5, 7))
            for st in (s, dataclasses.replace(s, trusted=False)):  # unchecked and checked calls
                a, b = fast.evaluate(st), slow.evaluate(st)
                np.testing.assert_allclose(a.h, b.h, rtol=1e-12, atol=1e-13)
                np.testing.assert_allclose(a.grad, b.grad, rtol=1e-10, atol=1e-12)
                np.testing.assert_allclose(a.curvature, b.curvature, rtol=1e-9, atol=1e-11)

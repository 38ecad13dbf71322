"""Directional SCA evaluation (Γ, ∇Γ, q̇ᵀ∇²Γq̇) for the control loop: torch autograd (float64),
the full closed-form Hessian, finite differences, both gradient strategies, bad input."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_same_in_threads

from boundary_learn import load_model
from boundary_learn.control.analytic import TanhMLPSCA
from boundary_learn.export.tanh_core import DirectionalMLP, MLPWeights, mlp_evaluate

MODELS = Path(__file__).resolve().parents[1] / "models"
SCA_FILES = ["panda_sca.npz", "panda_sca_distance.npz", "panda_sca_paper_arch.npz"]


def _random_net(widths: list[int], seed: int) -> MLPWeights:
    rng = np.random.default_rng(seed)
    ws = tuple(rng.standard_normal((b, a)) * (1.5 / np.sqrt(a))
               for a, b in itertools.pairwise(widths))
    bs = tuple(0.3 * rng.standard_normal(b) for b in widths[1:])
    return MLPWeights(ws, bs)


def _torch_directional(net: MLPWeights, u: np.ndarray, du: np.ndarray) -> tuple[float, ...]:
    ws = [torch.tensor(w) for w in net.weights]
    bs = [torch.tensor(b) for b in net.biases]

    def f(x: torch.Tensor) -> torch.Tensor:
        for w, b in zip(ws[:-1], bs[:-1], strict=True):
            x = torch.tanh(x @ w.T + b)
        return (x @ ws[-1].T + bs[-1])[0]

    x = torch.tensor(u)
    g = torch.autograd.functional.jacobian(f, x).numpy()
    h = torch.autograd.functional.hessian(f, x).numpy()
    return float(f(x)), g, float(du @ h @ du)


@pytest.mark.parametrize("forward", [True, False])
@pytest.mark.parametrize("widths", [[7, 80, 50, 30, 10, 1], [7, 256, 128, 1], [5, 16, 1]])
def test_directional_matches_autograd_and_hessian(widths: list[int], forward: bool) -> None:
    net = _random_net(widths, seed=len(widths))
    kern = DirectionalMLP(net, forward_gradient=forward)
    rng = np.random.default_rng(0)
    for _ in range(5):
        u, du = rng.standard_normal(widths[0]), rng.standard_normal(widths[0])
        v, g, c = kern(u, du)
        tv, tg, tc = _torch_directional(net, u, du)
        assert v == pytest.approx(tv, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(g, tg, rtol=1e-11, atol=1e-12)
        assert c == pytest.approx(tc, rel=1e-10, abs=1e-11)
        _, _, hess = mlp_evaluate(net, u[None], order=2)
        assert hess is not None
        assert c == pytest.approx(float(du @ hess[0, 0] @ du), rel=1e-11, abs=1e-12)


def test_strategy_choice_by_width() -> None:
    assert DirectionalMLP(_random_net([7, 80, 50, 1], 0))._fwd
    assert not DirectionalMLP(_random_net([7, 256, 256, 1], 0))._fwd
    with pytest.raises(ValueError, match="one-output"):
        DirectionalMLP(_random_net([7, 8, 2], 0))


@pytest.mark.parametrize("name", SCA_FILES)
def test_shipped_models_directional_equals_full(name: str) -> None:
    model = load_model(MODELS / name)
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(model.lower, model.upper)
        dq = rng.uniform(-2.0, 2.0, q.shape)
        v, g, c = model.evaluate_directional(q, dq)
        v0, g0, h0 = model.evaluate(q)
        assert v == pytest.approx(v0, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(g, g0, rtol=1e-11, atol=1e-11 * np.abs(g0).max())
        assert c == pytest.approx(float(dq @ h0 @ dq), rel=1e-10, abs=1e-10)
        # second derivative of t ↦ Γ(q + t q̇) by central differences
        e = 1e-3
        fd = (model.value(q + e * dq) - 2.0 * v0 + model.value(q - e * dq)) / e**2
        assert c == pytest.approx(fd, rel=2e-3, abs=2e-3 * (1.0 + abs(v0)))


def test_directional_rejects_bad_input() -> None:
    model = load_model(MODELS / "panda_sca_paper_arch.npz")
    q = np.zeros(7)
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        model.evaluate_directional(np.zeros(6), q)
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        model.evaluate_directional(q, np.zeros((2, 7)))
    bad = q.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        model.evaluate_directional(q, bad)
    bad[3] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        model.evaluate_directional(bad, q)


def test_analytic_stand_in_directional() -> None:
    names = [f"j{i}" for i in range(7)]
    sca = TanhMLPSCA.random(names, seed=3, value_at=np.zeros(7), value=2.0)
    rng = np.random.default_rng(2)
    for _ in range(5):
        q, dq = rng.standard_normal(7), rng.standard_normal(7)
        v, g, c = sca.evaluate_directional(q, dq)
        v0, g0, h0 = sca.evaluate(q)
        assert v == pytest.approx(v0, rel=1e-12)
        np.testing.assert_allclose(g, g0, rtol=1e-11, atol=1e-13)
        assert c == pytest.approx(float(dq @ h0 @ dq), rel=1e-10, abs=1e-12)


def test_barrier_uses_directional_and_matches_hessian_path(panda) -> None:
    from boundary_learn.control import PinocchioDynamics
    from boundary_learn.control.constraints.self_collision import SelfCollisionBarrier

    model = load_model(MODELS / "panda_sca_paper_arch.npz")

    class HessianOnly:  # the same model without evaluate_directional
        joint_names = model.joint_names
        n_joints = model.n_joints
        evaluate = staticmethod(model.evaluate)

    dyn = PinocchioDynamics.from_robot(panda)  # the shipped models are Panda models
    fast = SelfCollisionBarrier(model, eps=0.5)
    slow = SelfCollisionBarrier(HessianOnly(), eps=0.5)
    # the model's own forward-mode kernel vs the adapter from the Hessian
    assert getattr(fast._directional, "__self__", None) is model
    assert getattr(slow._directional, "__self__", None) is not slow.sca
    rng = np.random.default_rng(4)
    for _ in range(5):
        s = dyn.compute(rng.uniform(dyn.lower, dyn.upper), rng.uniform(-1.5, 1.5, 7))
        for st in (s, dataclasses.replace(s, trusted=False)):  # unchecked and checked calls
            a, b = fast.evaluate(st), slow.evaluate(st)
            np.testing.assert_allclose(a.h, b.h, rtol=1e-13)
            np.testing.assert_allclose(a.grad, b.grad, rtol=1e-11, atol=1e-12)
            np.testing.assert_allclose(a.curvature, b.curvature, rtol=1e-10, atol=1e-10)
    assert fast._unchecked


def test_directional_kernel_is_thread_safe() -> None:
    kern = DirectionalMLP(_random_net([7, 40, 30, 1], seed=9))
    rng = np.random.default_rng(8)
    cases = [(rng.standard_normal(7), rng.standard_normal(7)) for _ in range(8)]
    assert_same_in_threads(kern, cases, repeats=50)

"""The one Tanh-MLP core (boundary_learn.export.tanh_core): every entry point against torch
autograd (float64) and finite differences on random networks; batch == loop; the copies that
call it (TanhMLPSCA, the level-set sampler) agree with it."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest

from boundary_learn.export import tanh_core as core
from boundary_learn.export.tanh_core import (
    DirectionalMLP,
    MLPWeights,
    StackedDirectionalMLP,
    StackedMLP,
    mlp_directional,
    mlp_evaluate,
    mlp_evaluate_single,
    mlp_value,
    mlp_value_grad,
    stacked_evaluate,
)

torch = pytest.importorskip("torch")

# (widths, seed): paper SCA shape, a wide one (reverse-gradient kernel), a multi-output JSDF-like
# one, a one-hidden-layer and a linear network.
NETS = [([7, 80, 50, 30, 10, 1], 0), ([7, 160, 140, 1], 1), ([5, 16, 12, 3], 2),
        ([4, 9, 1], 3), ([6, 1], 4)]


def _net(widths: list[int], seed: int, dtype: type = np.float64) -> MLPWeights:
    rng = np.random.default_rng(seed)
    ws: tuple[np.ndarray, ...] = tuple(
        (rng.standard_normal((b, a)) * (1.5 / np.sqrt(a))).astype(dtype)
        for a, b in itertools.pairwise(widths))
    bs: tuple[np.ndarray, ...] = tuple((0.3 * rng.standard_normal(b)).astype(dtype)
                                       for b in widths[1:])
    return MLPWeights(ws, bs)


def _torch_f(net: MLPWeights):
    ws = [torch.tensor(w) for w in net.weights]
    bs = [torch.tensor(b) for b in net.biases]

    def f(x):
        for w, b in zip(ws[:-1], bs[:-1], strict=True):
            x = torch.tanh(x @ w.T + b)
        return x @ ws[-1].T + bs[-1]

    return f


def _torch_all(net: MLPWeights, u: np.ndarray, du: np.ndarray):
    """Value (O,), Jacobian (O, I), Hessians (O, I, I), curvature (O,) by autograd, float64."""
    f = _torch_f(net)
    x = torch.tensor(u)
    y = f(x).numpy()
    jac = torch.autograd.functional.jacobian(f, x).numpy()
    hess = np.stack([torch.autograd.functional.hessian(lambda z, o=o: f(z)[o], x).numpy()
                     for o in range(net.n_out)])
    d = torch.tensor(du)
    curv = torch.func.jvp(lambda z: torch.func.jvp(f, (z,), (d,))[1], (x,), (d,))[1].numpy()
    return y, jac, hess, curv


@pytest.mark.parametrize(("widths", "seed"), NETS)
def test_every_entry_point_matches_autograd(widths: list[int], seed: int) -> None:
    net = _net(widths, seed)
    rng = np.random.default_rng(seed + 10)
    u = rng.standard_normal((4, widths[0]))
    du = rng.standard_normal((4, widths[0]))
    y, g, h = mlp_evaluate(net, u, order=2)
    assert g is not None and h is not None
    yd, gd, cd = mlp_directional(net, u, du)
    for b in range(len(u)):
        ty, tj, th, tc = _torch_all(net, u[b], du[b])
        np.testing.assert_allclose(y[b], ty, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(g[b], tj, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(h[b], th, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(yd[b], ty, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(gd[b], tj, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(cd[b], tc, rtol=1e-10, atol=1e-11)
        if net.n_out == 1:
            v1, g1, h1 = mlp_evaluate_single(net, u[b])
            assert v1 == pytest.approx(float(ty[0]), rel=1e-13, abs=1e-14)
            np.testing.assert_allclose(g1, tj[0], rtol=1e-11, atol=1e-13)
            np.testing.assert_allclose(h1, th[0], rtol=1e-10, atol=1e-12)
            for fwd in (True, False):
                v2, g2, c2 = DirectionalMLP(net, forward_gradient=fwd)(u[b], du[b])
                assert v2 == pytest.approx(float(ty[0]), rel=1e-13, abs=1e-14)
                np.testing.assert_allclose(g2, tj[0], rtol=1e-11, atol=1e-13)
                assert c2 == pytest.approx(float(tc[0]), rel=1e-10, abs=1e-11)
    np.testing.assert_allclose(mlp_value(net, u), y, rtol=1e-14, atol=1e-15)
    _, g1b, h1b = mlp_evaluate(net, u, order=1)
    assert h1b is None and g1b is not None
    np.testing.assert_allclose(g1b, g, rtol=1e-12, atol=1e-14)
    if net.n_out == 1:
        v, gv = mlp_value_grad(net, u)
        np.testing.assert_allclose(v, y[:, 0], rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(gv, g[:, 0], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize(("widths", "seed"), NETS[:3])
def test_finite_differences(widths: list[int], seed: int) -> None:
    """∇y, ∇²y and u̇ᵀ∇²y u̇ against central differences of the value / gradient."""
    net = _net(widths, seed)
    rng = np.random.default_rng(seed + 20)
    u, du = rng.standard_normal(widths[0]), rng.standard_normal(widths[0])
    y, g, h = mlp_evaluate(net, u[None], order=2)
    assert g is not None and h is not None
    e = 1e-5
    eye = np.eye(widths[0])
    def val(x: np.ndarray) -> np.ndarray:
        return mlp_value(net, x[None])[0]

    def grad(x: np.ndarray) -> np.ndarray:
        out = mlp_evaluate(net, x[None], 1)[1]
        assert out is not None
        return out[0]

    fd_g = np.stack([(val(u + e * eye[i]) - val(u - e * eye[i])) / (2 * e)
                     for i in range(widths[0])], axis=-1)
    np.testing.assert_allclose(g[0], fd_g, rtol=1e-6, atol=1e-8)
    fd_h = np.stack([(grad(u + e * eye[i]) - grad(u - e * eye[i])) / (2 * e)
                     for i in range(widths[0])], axis=-1)
    np.testing.assert_allclose(h[0], fd_h, rtol=1e-6, atol=1e-7)
    t = 1e-4
    fd_c = (val(u + t * du) - 2 * y[0] + val(u - t * du)) / t**2
    c = mlp_directional(net, u[None], du[None])[2][0]
    np.testing.assert_allclose(c, fd_c, rtol=1e-5, atol=1e-5)


def test_batch_equals_loop_and_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    net = _net([7, 40, 30, 1], 5)
    rng = np.random.default_rng(7)
    u, du = rng.standard_normal((37, 7)), rng.standard_normal((37, 7))
    y, g, h = mlp_evaluate(net, u, order=2)
    assert g is not None and h is not None
    yd, gd, cd = mlp_directional(net, u, du)
    kern = DirectionalMLP(net)
    for b in range(len(u)):
        v1, g1, h1 = mlp_evaluate_single(net, u[b])
        assert v1 == pytest.approx(y[b, 0], rel=1e-14, abs=1e-15)
        np.testing.assert_allclose(g1, g[b, 0], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(h1, h[b, 0], rtol=1e-12, atol=1e-14)
        v2, g2, c2 = kern(u[b], du[b])
        assert v2 == pytest.approx(yd[b, 0], rel=1e-14, abs=1e-15)
        np.testing.assert_allclose(g2, gd[b, 0], rtol=1e-12, atol=1e-14)
        assert c2 == pytest.approx(cd[b, 0], rel=1e-11, abs=1e-13)
        assert c2 == pytest.approx(float(du[b] @ h[b, 0] @ du[b]), rel=1e-10, abs=1e-12)
    # chunked batches (B > _CHUNK) equal one pass
    monkeypatch.setattr(core, "_CHUNK", 8)
    yc, gc, hc = mlp_evaluate(net, u, order=2)
    np.testing.assert_array_equal(yc, y)
    np.testing.assert_allclose(gc, g, rtol=1e-14, atol=1e-16)  # type: ignore[arg-type]
    np.testing.assert_allclose(hc, h, rtol=1e-14, atol=1e-16)  # type: ignore[arg-type]


def test_stacked_networks_equal_one_at_a_time() -> None:
    nets = [_net([3, 12, 10, 1], s) for s in range(4)]
    rng = np.random.default_rng(3)
    u = rng.standard_normal((4, 6, 3))
    y, g, h = stacked_evaluate(StackedMLP.stack(nets), u, order=2)
    assert g is not None and h is not None
    for i, net in enumerate(nets):
        yi, gi, hi = mlp_evaluate(net, u[i], order=2)
        np.testing.assert_allclose(y[i], yi[:, 0], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(g[i], gi[:, 0], rtol=1e-12, atol=1e-14)  # type: ignore[index]
        np.testing.assert_allclose(h[i], hi[:, 0], rtol=1e-12, atol=1e-14)  # type: ignore[index]
    with pytest.raises(ValueError, match="share their widths"):
        StackedMLP.stack([nets[0], _net([3, 5, 1], 9)])


@pytest.mark.parametrize("widths", [[3, 12, 10, 8, 1], [3, 9, 1], [3, 1]])
def test_stacked_directional_kernel_in_an_outer_frame(widths: list[int]) -> None:
    """Network i on uᵢ = Rᵢᵀxᵢ: value, outer-frame gradient Rᵢ∇y and ẋᵀRᵢ∇²yRᵢᵀẋ."""
    nets = [_net(widths, 30 + s) for s in range(3)]
    kern = StackedDirectionalMLP(nets)
    rng = np.random.default_rng(4)
    k = 5
    rot = np.stack([np.linalg.qr(rng.standard_normal((3, 3)))[0] for _ in nets])
    x = rng.standard_normal((k, len(nets), 3))
    xdot = rng.standard_normal((k, len(nets), 3))
    b = kern.scratch(k)
    b.xt[...] = x
    b.zeta[...] = np.sqrt(2.0) * xdot
    val, gw = kern.run(b, rot)
    curv = -b.yq.sum(axis=0) if kern.widths else np.zeros((k, len(nets)))
    for i, net in enumerate(nets):
        ui = x[:, i] @ rot[i]  # rows: Rᵢᵀ xᵢ
        y, g, h = mlp_evaluate(net, ui, order=2)
        assert g is not None and h is not None
        np.testing.assert_allclose(val[:, i] + kern.bo[i], y[:, 0], rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(gw[:, i], g[:, 0] @ rot[i].T, rtol=1e-12, atol=1e-14)
        pd = xdot[:, i] @ rot[i]
        want = np.einsum("bi,bij,bj->b", pd, h[:, 0], pd)
        np.testing.assert_allclose(curv[:, i], want, rtol=1e-11, atol=1e-13)


def test_float32_weights_stay_float32_and_bad_shapes() -> None:
    net = _net([7, 20, 1], 6, dtype=np.float32)
    u = np.random.default_rng(0).standard_normal((5, 7)).astype(np.float32)
    y, g = mlp_value_grad(net, u)
    assert y.dtype == np.float32 and g.dtype == np.float32
    ref = _net([7, 20, 1], 6)
    y64, g64 = mlp_value_grad(ref, u.astype(np.float64))
    np.testing.assert_allclose(y, y64, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(g, g64, rtol=1e-4, atol=1e-5)
    two = _net([7, 8, 2], 0)
    for fn in (lambda: mlp_value_grad(two, u), lambda: mlp_evaluate_single(two, u[0]),
               lambda: DirectionalMLP(two)):
        with pytest.raises(ValueError, match="one-output"):
            fn()
    with pytest.raises(ValueError, match="mismatch"):
        MLPWeights((np.zeros((3, 2)),), (np.zeros(2),))


def test_callers_use_the_core() -> None:
    """TanhMLPSCA and the level-set sampler give the core's numbers (they hold no copy)."""
    from boundary_learn.certify.levelset import value_and_gradient, value_only
    from boundary_learn.control.analytic import TanhMLPSCA

    names = [f"j{i}" for i in range(7)]
    sca = TanhMLPSCA.random(names, seed=2, value_at=np.zeros(7), value=0.7)
    assert sca.evaluate(np.zeros(7))[0] == pytest.approx(0.7, abs=1e-12)  # b_out shift applied
    rng = np.random.default_rng(5)
    q = rng.standard_normal((6, 7))
    y, g, h = mlp_evaluate(sca.net, q, order=2)
    v, _, hb = sca.evaluate(q)
    np.testing.assert_allclose(v, y[:, 0], rtol=1e-14)
    np.testing.assert_allclose(hb, h[:, 0], rtol=1e-12, atol=1e-14)  # type: ignore[index]
    _, _, h1 = sca.evaluate(q[0])
    np.testing.assert_allclose(h1, hb[0], rtol=1e-12, atol=1e-14)
    _, _, c = sca.evaluate_directional(q[0], q[1])
    assert c == pytest.approx(float(q[1] @ h1 @ q[1]), rel=1e-10, abs=1e-12)

    class Model:  # an exported-model look-alike: anything with a one-output ``.net``
        net = sca.net

    vl, gl = value_and_gradient(Model(), q)
    np.testing.assert_allclose(vl, y[:, 0], rtol=1e-14)
    np.testing.assert_allclose(gl, g[:, 0], rtol=1e-12, atol=1e-14)  # type: ignore[index]
    np.testing.assert_allclose(value_only(Model(), q), y[:, 0], rtol=1e-14)


def test_core_is_torch_free() -> None:
    code = ("import sys, boundary_learn.export.tanh_core, boundary_learn.export.mlp; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr

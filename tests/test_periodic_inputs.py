"""Periodic input features (issue 18, item 3): joints whose range spans a full turn enter an SCA
network as (sin q, cos q) — in the numpy evaluator and its derivatives, the torch trainer, the
export, refinement's re-import and the generated C.

Derivatives are checked against torch autograd (float64) and finite differences; periodicity is
exact at ±π.
"""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch

from boundary_learn.export.evaluators import SCAModel, load_model, mlp_to_arrays
from boundary_learn.export.input_map import PeriodicInputMap, periodic_joints
from boundary_learn.export.mlp import MLPWeights
from boundary_learn.export.modelfile import read_model_file, write_model_file
from boundary_learn.training.mlp import TanhMLP
from boundary_learn.training.sca import tanh_mlp_from_weights

N = 6
PERIODIC = (0, 2, 5)
LOWER = np.array([-2 * math.pi, -2.0, -math.pi, -1.5, -2.5, -2 * math.pi])
UPPER = -LOWER


def _meta(periodic=PERIODIC) -> dict:
    names = [f"j{i}" for i in range(N)]
    meta = {"kind": "sca", "form": "classification",
            "robot": {"name": "toy", "joint_names": names, "lower": LOWER.tolist(),
                      "upper": UPPER.tolist(), "urdf_sha256": "0" * 64}}
    if periodic:
        meta["input_map"] = PeriodicInputMap(N, periodic).to_meta()
    return meta


def _torch_model(seed: int = 0) -> TanhMLP:
    torch.manual_seed(seed)
    m = TanhMLP((N + len(PERIODIC), 24, 16, 1), in_center=0.5 * (LOWER + UPPER),
                in_scale=0.5 * (UPPER - LOWER), periodic=PERIODIC).double()
    with torch.no_grad():
        for lin in m.linears:
            lin.bias.uniform_(-0.5, 0.5)
    return m


@pytest.fixture(scope="module")
def pair() -> tuple[TanhMLP, SCAModel]:
    tm = _torch_model()
    return tm, SCAModel(_meta(), tm.export())


def test_which_joints_are_periodic():
    assert periodic_joints(LOWER, UPPER) == PERIODIC
    assert periodic_joints([-1.0, -np.inf], [1.0, np.inf]) == (1,)  # continuous
    assert periodic_joints([-2.8973] * 7, [2.8973] * 7) == ()  # the Panda: none


def test_value_gradient_hessian_equal_torch_autograd(pair):
    tm, m = pair
    rng = np.random.default_rng(0)
    q = rng.uniform(LOWER, UPPER, size=(5, N))

    def f(x: torch.Tensor) -> torch.Tensor:
        return tm(x[None])[0, 0]

    v, g, h = m.evaluate(q)
    for i in range(len(q)):
        x = torch.tensor(q[i], dtype=torch.float64, requires_grad=True)
        assert v[i] == pytest.approx(float(f(x).detach()), rel=1e-12, abs=1e-12)
        gt = torch.autograd.grad(f(x), x)[0].numpy()
        np.testing.assert_allclose(g[i], gt, rtol=1e-10, atol=1e-12)
        ht = torch.autograd.functional.hessian(f, x).numpy()
        np.testing.assert_allclose(h[i], ht, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(m.gradient(q), g, rtol=0, atol=1e-14)
    assert m.value(q[0]) == pytest.approx(v[0], abs=1e-15)


def test_derivatives_against_finite_differences(pair):
    _, m = pair
    q = np.random.default_rng(1).uniform(LOWER, UPPER, size=N)
    e = 1e-6
    g_fd = np.array([(m.value(q + e * d) - m.value(q - e * d)) / (2 * e) for d in np.eye(N)])
    np.testing.assert_allclose(m.gradient(q), g_fd, rtol=1e-6, atol=1e-8)
    h_fd = np.array([(m.gradient(q + e * d) - m.gradient(q - e * d)) / (2 * e)
                     for d in np.eye(N)])
    np.testing.assert_allclose(m.evaluate(q)[2], h_fd, rtol=1e-5, atol=1e-7)


def test_directional_is_the_hessian_quadratic_form(pair):
    _, m = pair
    rng = np.random.default_rng(2)
    for _ in range(5):
        q, dq = rng.uniform(LOWER, UPPER), rng.normal(size=N)
        v, g, h = m.evaluate(q)
        vd, gd, c = m.evaluate_directional(q, dq)
        assert vd == pytest.approx(v, abs=1e-13)
        np.testing.assert_allclose(gd, g, atol=1e-13)
        assert c == pytest.approx(dq @ h @ dq, rel=1e-10, abs=1e-12)


def test_exactly_periodic_at_plus_minus_pi_and_a_full_turn(pair):
    _, m = pair
    q = np.random.default_rng(3).uniform(LOWER, UPPER, size=N)
    for j in PERIODIC:
        a, b = q.copy(), q.copy()
        a[j], b[j] = math.pi, -math.pi
        assert m.value(a) == pytest.approx(m.value(b), abs=1e-12)
        np.testing.assert_allclose(m.gradient(a), m.gradient(b), atol=1e-12)
    c = q.copy()
    c[0] = q[0] - 2 * math.pi if q[0] > 0 else q[0] + 2 * math.pi  # still inside ±2π
    assert m.value(c) == pytest.approx(m.value(q), abs=1e-12)
    d = q.copy()
    d[1] = q[1] + 0.5  # a linear joint is not periodic
    assert abs(m.value(d) - m.value(q)) > 1e-9


def test_model_file_round_trip_and_refine_reimport(pair, tmp_path):
    _, m = pair
    p = write_model_file(tmp_path / "p.npz", mlp_to_arrays(m.net), m.meta)
    m2 = load_model(p)
    assert m2.input_map is not None and list(m2.input_map.periodic) == list(PERIODIC)
    q = np.random.default_rng(4).uniform(LOWER, UPPER, size=(3, N))
    np.testing.assert_array_equal(m2.value(q), m.value(q))
    # refinement's fine-tuning model computes the same function (float32 weights)
    back = tanh_mlp_from_weights(m.net, LOWER, UPPER, 1.0, PERIODIC)
    with torch.no_grad():
        out = back(torch.tensor(q, dtype=torch.float32))[:, 0].double().numpy()
    np.testing.assert_allclose(out, m.value(q), rtol=1e-4, atol=1e-4)
    # a network whose width does not match the map is refused
    meta = dict(m.meta)
    meta["input_map"] = PeriodicInputMap(N, (0,)).to_meta()
    with pytest.raises(Exception, match="periodic"):
        SCAModel(meta, m.net)


def test_train_sca_periodic_on_the_ur5(tmp_path):
    """Every UR5 joint spans a full turn: the trained model records them and equals its torch
    network; ``--periodic none`` keeps raw inputs."""
    from typer.testing import CliRunner

    from boundary_learn_cli.main import app

    r = CliRunner()
    data = tmp_path / "d"
    res = r.invoke(app, ["sample", "self-collision", "--robot", "ur5", "--n", "600", "--strategy",
                         "uniform", "--seed", "3", "--out", str(data), "--workers", "1",
                         "--shard-size", "600"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "p.npz"
    res = r.invoke(app, ["train", "sca", "--data", str(data), "--out", str(out), "--arch",
                         "16,8", "--epochs", "2", "--device", "cpu"])
    assert res.exit_code == 0, res.output
    meta, _ = read_model_file(out)
    ur5 = meta["robot"]
    assert meta["input_map"]["joints"] == list(periodic_joints(ur5["lower"], ur5["upper"]))
    assert len(meta["input_map"]["joints"]) >= 5 and "sin, cos" in meta["units"]["input"]
    m = load_model(out)
    assert m.net.n_in == 6 + len(meta["input_map"]["joints"])
    ev = r.invoke(app, ["evaluate", str(out), "--data", str(data), "--json"])
    assert ev.exit_code == 0 and json.loads(ev.output)["rows"] == 600
    raw = tmp_path / "r.npz"
    res = r.invoke(app, ["train", "sca", "--data", str(data), "--out", str(raw), "--arch",
                         "16,8", "--epochs", "1", "--device", "cpu", "--periodic", "none"])
    assert res.exit_code == 0, res.output
    assert "input_map" not in read_model_file(raw)[0]
    bad = r.invoke(app, ["train", "sca", "--data", str(data), "--out", str(tmp_path / "x.npz"),
                         "--periodic", "sometimes"])
    assert bad.exit_code == 2 and "--periodic" in bad.output


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no C compiler")
def test_generated_c_of_a_periodic_model_equals_numpy(pair, tmp_path):
    from boundary_learn.export.c.compiled import to_compiled

    _, m = pair
    m.path = None
    meta = dict(m.meta)
    p = write_model_file(tmp_path / "p.npz", mlp_to_arrays(m.net), meta)
    mn = load_model(p)
    mc = to_compiled(mn, cache_dir=tmp_path / "cache")
    rng = np.random.default_rng(5)
    q = rng.uniform(LOWER, UPPER, size=(200, N))
    v, g, h = mn.evaluate(q)
    vc, gc, hc = mc.evaluate(q)
    scale = lambda a: max(float(np.max(np.abs(a))), 1e-300)  # noqa: E731
    assert np.max(np.abs(vc - v)) / scale(v) < 1e-12
    assert np.max(np.abs(gc - g)) / scale(g) < 1e-12
    assert np.max(np.abs(hc - h)) / scale(h) < 1e-12
    for i in range(20):
        dq = rng.normal(size=N)
        a, b = mn.evaluate_directional(q[i], dq), mc.evaluate_directional(q[i], dq)
        assert b[0] == pytest.approx(a[0], rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(b[1], a[1], rtol=1e-11, atol=1e-12)
        assert b[2] == pytest.approx(a[2], rel=1e-10, abs=1e-11)
    assert isinstance(mc.net, MLPWeights)

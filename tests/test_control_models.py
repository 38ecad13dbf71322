"""The controller with the trained model files (skipped for a robot whose ``models/`` files are
missing), the analytic stand-ins against the evaluator interfaces, and the Hessian adapter of
``evaluate_directional`` against the shipped models' own."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from control_arms import ROBOTS, arm

from boundary_learn.control import (
    JSDFEvaluator,
    JSDFHessianEvaluator,
    LinearDS,
    SCAEvaluator,
    SCAHessianEvaluator,
    TanhMLPSCA,
    as_directional,
    controller_for,
    directional_from_hessian,
)

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.mark.parametrize("name", ROBOTS)
def test_standins_satisfy_the_interfaces(name: str) -> None:
    a = arm(name)
    sca = TanhMLPSCA.random(a.dyn.joint_names)
    jsdf = a.jsdf()
    assert isinstance(sca, SCAEvaluator) and isinstance(jsdf, JSDFEvaluator)
    assert tuple(jsdf.link_names) == tuple(a.profile.sphere_links)

    class HessianOnly:  # evaluate only: the minimal protocol, not the full one
        joint_names = a.dyn.joint_names
        n_joints = a.n

        def evaluate(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
            return sca.evaluate(q)

    h = HessianOnly()
    assert isinstance(h, SCAHessianEvaluator) and not isinstance(h, SCAEvaluator)
    assert isinstance(as_directional(h), SCAEvaluator)
    assert as_directional(sca) is sca  # a native evaluate_directional is used as it is
    assert isinstance(directional_from_hessian(jsdf), JSDFHessianEvaluator)


def _model(kind: str, name: str = "panda"):  # type: ignore[no-untyped-def]
    from boundary_learn import load_model

    p = MODELS / arm(name).profile.model_file(kind)
    if not p.exists():
        pytest.skip(f"no trained {kind} model {p.name}")
    return load_model(p, robot=arm(name).robot)


@pytest.mark.parametrize("name", ROBOTS)
def test_hessian_adapter_equals_native_directional_sca(name: str,
                                                       rng: np.random.Generator) -> None:
    sca = _model("sca", name)
    ad = directional_from_hessian(sca)
    assert ad.joint_names == sca.joint_names and ad.margin == sca.margin  # attributes forwarded
    a = arm(name)
    for _ in range(10):
        q = rng.uniform(a.robot.lower, a.robot.upper)
        dq = rng.uniform(-2, 2, a.n)
        v0, g0, c0 = sca.evaluate_directional(q, dq)
        v1, g1, c1 = ad.evaluate_directional(q, dq)
        assert abs(v1 - v0) <= 1e-10 and abs(c1 - c0) <= 1e-10 * max(1.0, abs(c0))
        np.testing.assert_allclose(g1, g0, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", ROBOTS)
def test_hessian_adapter_equals_native_directional_jsdf(name: str,
                                                        rng: np.random.Generator) -> None:
    jsdf = _model("jsdf", name)
    ad = directional_from_hessian(jsdf)
    assert tuple(ad.link_names) == tuple(jsdf.link_names)
    a = arm(name)
    for _ in range(5):
        q = rng.uniform(a.robot.lower, a.robot.upper)
        dq = rng.uniform(-2, 2, a.n)
        for x in (rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.6, 0.6, (3, 3))):
            native = jsdf.evaluate_directional(q, dq, x)
            adapted = ad.evaluate_directional(q, dq, x)
            for u, w in zip(adapted, native, strict=True):
                assert u.shape == w.shape
                np.testing.assert_allclose(u, w, rtol=0, atol=1e-10)
        # the trusted fast path: (K, 3) points, checked=False
        X = rng.uniform(-0.6, 0.6, (2, 3))
        for u, w in zip(ad.evaluate_directional(q, dq, X, checked=False),
                        jsdf.evaluate_directional(q, dq, X, checked=False), strict=True):
            np.testing.assert_allclose(u, w, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", ROBOTS)
def test_step_with_trained_models(name: str) -> None:
    a = arm(name)
    sca = _model("sca", name)
    assert isinstance(sca, SCAEvaluator)
    jsdf = None
    if (MODELS / a.profile.model_file("jsdf")).exists():
        jsdf = _model("jsdf", name)
        assert isinstance(jsdf, JSDFEvaluator)
    x0 = a.x_home()
    obstacles = [(x0 + np.array([0.15, -0.15, -0.05]), 0.05)] if jsdf else []
    dyn, qp = controller_for(a.profile, LinearDS(x0 + np.array([0.1, -0.2, -0.1]), 5.0),
                             robot=a.robot, sca=sca, jsdf=jsdf, obstacles=obstacles)
    q, dq = a.home.copy(), np.zeros(a.n)
    for _ in range(200):
        tau, diag = qp.step(dyn.compute(q, dq))
        assert np.isfinite(tau).all() and diag.fallback_level < 2
        dq = dq + 1e-3 * dyn.forward_dynamics(q, dq, tau)
        q = q + 1e-3 * dq
    assert float(sca.evaluate(q)[0]) > 0

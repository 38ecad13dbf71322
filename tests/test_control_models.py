"""The controller with the trained model files (skipped while ``models/`` has none), and the
analytic stand-ins against the evaluator interfaces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from boundary_learn.control import (
    JSDFEvaluator,
    LinearDS,
    PinocchioDynamics,
    SCAEvaluator,
    SphereJSDF,
    TanhMLPSCA,
    panda_controller,
)

MODELS = Path(__file__).resolve().parents[1] / "models"
HOME = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])


def test_standins_satisfy_the_interfaces() -> None:
    dyn = PinocchioDynamics.panda()
    assert isinstance(TanhMLPSCA.random(dyn.joint_names), SCAEvaluator)
    assert isinstance(SphereJSDF(dyn.model), JSDFEvaluator)


@pytest.mark.skipif(not (MODELS / "panda_sca.npz").exists(), reason="no trained SCA model yet")
def test_step_with_trained_sca_model() -> None:
    from boundary_learn import load_model

    sca = load_model(MODELS / "panda_sca.npz")
    assert isinstance(sca, SCAEvaluator)
    jsdf = None
    if (MODELS / "panda_jsdf.npz").exists():
        jsdf = load_model(MODELS / "panda_jsdf.npz")
        assert isinstance(jsdf, JSDFEvaluator)
    dyn, qp = panda_controller(LinearDS([0.4, -0.2, 0.4], 5.0), sca=sca, jsdf=jsdf,
                               obstacles=[([0.45, -0.15, 0.45], 0.05)] if jsdf else ())
    q, dq = HOME.copy(), np.zeros(7)
    for _ in range(200):
        tau, diag = qp.step(dyn.compute(q, dq))
        assert np.isfinite(tau).all() and diag.fallback_level < 2
        dq = dq + 1e-3 * dyn.forward_dynamics(q, dq, tau)
        q = q + 1e-3 * dq
    assert float(sca.evaluate(q)[0]) > 0

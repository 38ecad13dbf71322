"""``bench controller``: quick run of the benchmark and of its CLI command."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner


def test_bench_controller_run_keys() -> None:
    from boundary_learn.bench.controller import run

    res = run(iterations=40, warmup=5, cvxpy_iterations=5, cvxpy_rebuild_iterations=2)
    for key in ("step_median_us", "step_p99_us", "ratios", "cvxpy", "cvxpy_rebuild",
                "evaluators", "fallback_levels"):
        assert key in res
    assert res["ratios"]["step_vs_cvxpy"] > 0
    assert np.isfinite(res["step_median_us"]) and res["step_p99_us"] >= res["step_median_us"]
    assert res["max_abs_tau_diff_Nm"] < 1e-3  # CVXPY solves the same QP
    assert res["qp_size"] == {"variables": 17, "rows": 25}
    json.dumps(res)


def test_bench_controller_cli_json() -> None:
    from boundary_learn_cli.main import app

    out = CliRunner().invoke(app, ["bench", "controller", "--iterations", "20",
                                   "--cvxpy-iterations", "3", "--cvxpy-rebuild-iterations", "1",
                                   "--json"])
    assert out.exit_code == 0, out.output
    res = json.loads(out.stdout)
    assert {"step_median_us", "step_p99_us"} <= set(res)
    assert "step_vs_cvxpy" in res["ratios"]

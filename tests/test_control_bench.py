"""``bench controller``: quick run of the benchmark and of its CLI command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.export.modelfile import ModelFileError


def test_bench_controller_run_keys() -> None:
    from boundary_learn.bench.controller import run

    res = run(iterations=40, warmup=5, cvxpy_iterations=5, cvxpy_rebuild_iterations=2)
    for key in ("step_median_us", "step_p99_us", "ratios", "cvxpy", "cvxpy_rebuild",
                "evaluators", "fallback_levels", "variants"):
        assert key in res
    assert res["ratios"]["step_vs_cvxpy"] > 0 and res["ratios"]["step_vs_cvxpy_parametrized"] > 0
    assert np.isfinite(res["step_median_us"]) and res["step_p99_us"] >= res["step_median_us"]
    assert res["step_max_us"] >= res["step_p99_us"]
    assert res["max_abs_tau_diff_Nm"] < 1e-3  # CVXPY solves the same QP
    # 25 + 14 joint-velocity + 14 joint-acceleration rows + 12 floor rows (2 per body that can
    # be lowered: links 2–6 and link 7 with the hand); one slack per joint for the acceleration
    assert res["qp_size"] == {"variables": 24, "rows": 65}
    assert "floor" in res["constraints"]
    # the headline is the campaign's controller: the models simulate() and campaign load
    assert res["evaluators"] == {"sca": "model file panda_sca.npz",
                                 "jsdf": "model file panda_jsdf.npz"}
    assert "campaign" in res["headline"]
    assert set(res["variants"]) == {"control_models", "headline_models_without_floor",
                                    "headline_models_full_hessians",
                                    "control_models_full_hessians", "pairwise_sca"}
    assert res["variants"]["pairwise_sca"]["evaluators"]["sca"] == \
        "model file panda_sca_pairwise.npz"
    assert res["variants"]["control_models"]["evaluators"]["sca"] == \
        "model file panda_sca_paper_arch.npz"
    assert not res["variants"]["headline_models_without_floor"]["floor"]
    for v in res["variants"].values():
        assert v["n"] == 20 and v["step_median_us"] > 0
        assert v["step_max_us"] >= v["step_p99_us"] >= v["step_median_us"]
    for k in ("cvxpy", "cvxpy_rebuild"):
        assert res[k]["step_max_us"] >= res[k]["step_median_us"]
    json.dumps(res)


def test_bench_controller_ur5_standins(tmp_path: Path) -> None:
    """Without model files (here: a profile naming files that exist neither in a model folder
    nor among the bundled models) the bench runs on analytic stand-ins, sized by the robot's
    profile."""
    import dataclasses

    from boundary_learn.bench.controller import run
    from boundary_learn.robot.profile import MODEL_KINDS, RobotProfile

    prof = dataclasses.replace(RobotProfile.bundled("ur5"),
                               models={k: f"none_{k.split('_')[0]}.npz" for k in MODEL_KINDS})
    res = run(iterations=30, warmup=5, cvxpy_iterations=3, cvxpy_rebuild_iterations=1,
              variants=False, profile=prof)
    assert res["robot"] == "ur5"
    assert res["evaluators"]["sca"].startswith("analytic stand-in (none_sca.npz not found)")
    # an explicit model file must load: a benchmark of a stand-in nobody asked for is refused
    with pytest.raises(ModelFileError, match="not found"):
        run(iterations=30, warmup=5, cvxpy_iterations=3, cvxpy_rebuild_iterations=1,
            variants=False, profile="ur5", sca_path=tmp_path / "none_sca.npz")
    assert "6 links" in res["evaluators"]["jsdf"]
    # 6 joints: 12 joint-limit + 12 velocity rows + C2 + 10 floor rows (upper arm, forearm,
    # wrists 1–3) + 6 C3 (one obstacle) + C4; UR5 publishes no acceleration limits, so no
    # acceleration rows; slacks: 6 (C3) + 1 (C4)
    assert res["qp_size"] == {"variables": 13, "rows": 42}
    assert "joint_acceleration" not in res["constraints"]
    assert res["max_abs_tau_diff_Nm"] < 1e-3
    assert res["fallback_levels"]["2"] == 0


def test_bench_controller_cli_json() -> None:
    from boundary_learn_cli.main import app

    out = CliRunner().invoke(app, ["bench", "controller", "--iterations", "20",
                                   "--cvxpy-iterations", "3", "--cvxpy-rebuild-iterations", "1",
                                   "--no-variants", "--json"])
    assert out.exit_code == 0, out.output
    res = json.loads(out.stdout)
    assert {"step_median_us", "step_p99_us", "step_max_us"} <= set(res)
    assert "step_vs_cvxpy" in res["ratios"] and res["variants"] == {}
    assert res["robot"] == "panda"
    out = CliRunner().invoke(app, ["bench", "controller", "--robot", "ur5", "--iterations", "10",
                                   "--cvxpy-iterations", "1", "--cvxpy-rebuild-iterations", "1",
                                   "--no-variants", "--json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["robot"] == "ur5"


def test_bench_controller_cli_bad_robot() -> None:
    from boundary_learn_cli.main import app

    out = CliRunner().invoke(app, ["bench", "controller", "--robot", "nosuch"])
    assert out.exit_code != 0
    assert "unknown robot 'nosuch'" in out.output and "Traceback" not in out.output


def test_bench_controller_cli_missing_model() -> None:
    from boundary_learn_cli.main import app

    out = CliRunner().invoke(app, ["bench", "controller", "--sca-model", "no/such.npz"])
    assert out.exit_code != 0
    assert "does not exist" in out.output and "Traceback" not in out.output


def test_cli_bench_on_an_arm_whose_home_violates_a_hard_row_says_so(tmp_path):
    """The TALOS left arm with --urdf alone: its home pose hangs below the default floor
    (z = 0), so no step solves at level 0. One line naming the rows, exit 2 (was an
    IndexError)."""
    from boundary_learn.robot.assets import example_robot_data_root
    from boundary_learn_cli.main import app

    urdf = example_robot_data_root() / "robots/talos_data/robots/talos_left_arm.urdf"
    if not urdf.is_file():
        pytest.skip("no TALOS arm in example-robot-data")
    out = CliRunner().invoke(app, ["bench", "controller", "--urdf", str(urdf), "--iterations",
                                   "10", "--cvxpy-iterations", "1",
                                   "--cvxpy-rebuild-iterations", "1", "--no-variants"])
    assert out.exit_code == 2, out.output
    assert "floor" in out.output and "robot init" in out.output
    assert "Traceback" not in out.output and "internal error" not in out.output

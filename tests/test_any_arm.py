"""Any arm, end to end, from the CLI: `robot init` → sample → train → evaluate → certify →
simulate on an arm given only by its URDF (the Kinova of example-robot-data: .dae meshes, one of
them open, continuous joints, touching joint housings), and the same stages on the bundled UR5.

Tiny sizes: this proves that every stage runs on a new arm and checks its outputs (robot
identity, joint count, finite metrics, exact-geometry truth in the simulation), not accuracy.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.robot.assets import example_robot_data_root
from boundary_learn_cli.main import app

pytestmark = pytest.mark.slow

KINOVA = example_robot_data_root() / "robots" / "kinova_description"


def run(*args: object):
    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, f"{' '.join(map(str, args))}\n{r.output}"
    return r


def _path(tmp: Path, robot_args: list[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    run("sample", "self-collision", *robot_args, "--n", 3000, "--strategy", "boundary",
        "--seed", 0, "--workers", 1, "--shard-size", 1500, "--out", tmp / "sca")
    run("sample", "self-collision", *robot_args, "--n", 2000, "--strategy", "uniform",
        "--distances", "--seed", 1, "--workers", 1, "--shard-size", 1000, "--out", tmp / "uni")
    run("sample", "self-collision", *robot_args, "--n", 1500, "--strategy", "boundary",
        "--seed", 2, "--workers", 1, "--shard-size", 1500, "--out", tmp / "near")
    run("sample", "jsdf", *robot_args, "--configs", 12, "--points-per-config", 200,
        "--seed", 0, "--workers", 1, "--out", tmp / "jsdf")
    run("train", "sca", "--data", tmp / "sca", "--out", tmp / "sca.npz", "--arch", "16,16",
        "--epochs", 3, "--batch-size", 512, "--uniform-test", tmp / "uni", "--near-test",
        tmp / "near", *robot_args)
    run("train", "jsdf", "--data", tmp / "jsdf", "--out", tmp / "jsdf.npz", "--arch", "8,8",
        "--epochs", 2, "--batch-size", 2048, *robot_args)
    r = run("evaluate", tmp / "sca.npz", "--data", tmp / "uni", "--json", *robot_args)
    out["evaluate"] = json.loads(r.stdout[r.stdout.index("{"):])
    run("certify", tmp / "sca.npz", "--n", 300, "--seed", 0, *robot_args)
    for scen in ("sca-jl", "all"):
        run("simulate", "--scenario", scen, *robot_args, "--sca-model", tmp / "sca.npz",
            "--jsdf-model", tmp / "jsdf.npz", "--duration", 0.1, "--no-plots",
            "--out", tmp / f"sim-{scen}")
        out[scen] = json.loads((tmp / f"sim-{scen}" / "metrics.json").read_text())
    return out


def _check(res: dict[str, object], n_joints: int) -> None:
    ev = res["evaluate"]
    assert isinstance(ev, dict) and ev
    for scen in ("sca-jl", "all"):
        m = res[scen]
        assert isinstance(m, dict)
        assert m["steps"] == 100
        assert np.isfinite(m["final_position_error_m"])
        assert np.isfinite(m["true_min_self_distance_m"])  # exact geometry, every step
        assert len(m["arm_limits"]["joint_names"]) == n_joints


def test_kinova_from_its_urdf_only(tmp_path: Path) -> None:
    prof = tmp_path / "kinova.toml"
    r = run("robot", "init", "--urdf", KINOVA / "robots" / "kinova.urdf", "--srdf",
            KINOVA / "srdf" / "kinova.srdf", "--out", prof)
    text = " ".join(r.output.split())  # rich wraps lines
    assert "continuous joints" in text and "the most manipulable" in text
    from boundary_learn.robot import RobotProfile

    p = RobotProfile.load(prof)
    assert p.end_effector == "j2s6s200_end_effector"
    _check(_path(tmp_path, ["--profile", str(prof)]), 6)


def test_ur5_every_stage(tmp_path: Path) -> None:
    _check(_path(tmp_path, ["--robot", "ur5"]), 6)


def test_kinova_intake_pairs_and_distance_signs() -> None:
    """The Kinova's SRDF leaves its joint housings enabled: link_4–link_5 are 0.125 mm apart in
    most configurations (and their hulls overlap by 1.8–3.7 cm in all), so every free
    configuration got a negative hull distance and the boundary sampler could not fill its near
    band (it ran for > 10 min on 300 rows). The intake disables such adjacent pairs, and the
    convex labeler's signed distance agrees in sign with the exact mesh labels."""
    from boundary_learn.robot import RobotModel
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    m = RobotModel.from_urdf(KINOVA / "robots" / "kinova.urdf", KINOVA / "srdf" / "kinova.srdf")
    key = ("j2s6s200_link_4", "j2s6s200_link_5")
    assert m.disabled_pairs[key] == "Adjacent" and "joint housing" in m.auto_disabled_pairs[key]
    q = m.sample_uniform(np.random.default_rng(0), 100)
    d = SelfCollisionLabeler(m, "convex").min_distance(q)
    hit = SelfCollisionLabeler(m, "mesh").collided(q)
    assert 0.0 < hit.mean() < 0.3
    assert np.mean((d > 0) == ~hit) >= 0.97
    assert np.median(d[~hit]) > 0.005  # free rows are not all "just touching"


_R = example_robot_data_root() / "robots"
OTHER_ARMS = {
    "xarm7": (_R / "xarm_description/urdf/xarm7.urdf", _R / "xarm_description/srdf/xarm7.srdf"),
    # z1: one collision mesh (GripperStator) stays open after repair and its qhull hull needs
    # the vertices rounded to 1 µm to close
    "z1": (_R / "z1_description/urdf/z1.urdf", _R / "z1_description/srdf/z1.srdf"),
    "so100": (_R / "so_arm_description/urdf/so100.urdf", None),  # no SRDF: pairs computed
}


@pytest.mark.parametrize("arm", sorted(OTHER_ARMS))
def test_other_example_robot_data_arms(arm: str, tmp_path: Path) -> None:
    """Further arms of example-robot-data, each given only by its URDF (and SRDF if it has one):
    every CLI stage runs without a traceback."""
    urdf, srdf = OTHER_ARMS[arm]
    prof = tmp_path / "p.toml"
    run("robot", "init", "--urdf", urdf, "--out", prof,
        *(["--srdf", srdf] if srdf else ["--samples", 2000]))
    from boundary_learn.robot import RobotProfile

    n = RobotProfile.load(prof).robot().n_joints
    _check(_path(tmp_path, ["--profile", str(prof)]), n)

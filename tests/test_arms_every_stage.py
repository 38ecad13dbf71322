"""Four more arms of example-robot-data through every CLI stage on the default (MuJoCo) plant,
as a new user would run them (issue 21): TIAGo (torso + arm; wheels and head locked), UR10 (the
joint-limited URDF, no SRDF), SO-101 (gripper locked, no SRDF) and Baxter (both arms, mimic
finger joints, its own SRDF) — each with ``robot init`` + ``--profile`` and with ``--urdf``
alone.

Tiny sizes: this proves that every stage runs and refuses nothing it should accept — robot
identity and pair sets agree from stage to stage, the MuJoCo plant compiles, the campaign finds
start poses with the geometry ``robot init`` measured — not accuracy. Violations in the
campaign are counted and reported (the models here are trained for seconds).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.robot.assets import example_robot_data_root
from boundary_learn_cli.main import app

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]

_R = example_robot_data_root() / "robots"

#: arm → (URDF, SRDF or None, robot init options).
ARMS: dict[str, tuple[Path, Path | None, list[str]]] = {
    "tiago": (_R / "tiago_description/robots/tiago_no_hand.urdf", None,
              ["--lock", "wheel_left_joint=0", "--lock", "wheel_right_joint=0",
               "--lock", "head_1_joint=0", "--lock", "head_2_joint=0", "--samples", 2000]),
    "ur10": (_R / "ur_description/urdf/ur10_joint_limited_robot.urdf", None, ["--samples", 2000]),
    "so101": (_R / "so_arm_description/urdf/so101.urdf", None,
              ["--lock", "gripper=0", "--samples", 2000]),
    "baxter": (_R / "baxter_description/urdf/baxter.urdf",
               _R / "baxter_description/srdf/baxter_manipulation.srdf",
               # fingers locked (the structured JSDF has no mimic joints in q; the mimic
               # fingers in q are covered by test_arm_with_its_urdf_alone and the fast tests)
               ["--end-effector", "right_gripper", "--lock", "l_gripper_l_finger_joint=0",
                "--lock", "r_gripper_l_finger_joint=0"]),
}
#: arms whose campaign (3 episodes) is part of the issue's target
CAMPAIGN_ARMS = ("tiago", "ur10", "so101")


def run(*args: object):
    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, f"{' '.join(map(str, args))}\n{r.output}"
    return r


def _stages(tmp: Path, robot_args: list[str], *, campaign: bool) -> dict[str, object]:
    out: dict[str, object] = {}
    run("sample", "self-collision", *robot_args, "--n", 2000, "--strategy", "boundary",
        "--seed", 0, "--workers", 1, "--shard-size", 1000, "--out", tmp / "sca")
    run("sample", "self-collision", *robot_args, "--n", 1000, "--strategy", "uniform",
        "--distances", "--seed", 1, "--workers", 1, "--shard-size", 1000, "--out", tmp / "uni")
    run("sample", "jsdf", *robot_args, "--configs", 12, "--points-per-config", 200,
        "--seed", 0, "--workers", 1, "--out", tmp / "jsdf")
    run("train", "sca", "--data", tmp / "sca", "--out", tmp / "sca.npz", "--arch", "16,16",
        "--epochs", 3, "--batch-size", 512, *robot_args)
    run("train", "jsdf", "--data", tmp / "jsdf", "--out", tmp / "jsdf.npz", "--arch", "8,8",
        "--epochs", 2, "--batch-size", 2048, *robot_args)
    r = run("evaluate", tmp / "sca.npz", "--data", tmp / "uni", "--json", *robot_args)
    out["evaluate"] = json.loads(r.stdout[r.stdout.index("{"):])
    run("certify", tmp / "sca.npz", "--n", 200, "--seed", 0, *robot_args)
    for scen in ("sca-jl", "all"):
        run("simulate", "--scenario", scen, *robot_args, "--sca-model", tmp / "sca.npz",
            "--jsdf-model", tmp / "jsdf.npz", "--duration", 0.1, "--no-plots",
            "--out", tmp / f"sim-{scen}")
        out[scen] = json.loads((tmp / f"sim-{scen}" / "metrics.json").read_text())
    if campaign:
        r = run("campaign", "--episodes", 3, "--seed", 0, "--duration", 3.0, *robot_args,
                "--sca-model", tmp / "sca.npz", "--jsdf-model", tmp / "jsdf.npz", "--json",
                "--out", tmp / "campaign")
        out["campaign"] = json.loads(r.stdout[r.stdout.index("{"):])
    run("bench", "controller", *robot_args, "--sca-model", tmp / "sca.npz", "--jsdf-model",
        tmp / "jsdf.npz", "--iterations", 20, "--cvxpy-iterations", 2,
        "--cvxpy-rebuild-iterations", 1,
        "--no-variants",
        "--json")
    return out


def _check(res: dict[str, object], n_joints: int) -> None:
    assert isinstance(res["evaluate"], dict) and res["evaluate"]
    for scen in ("sca-jl", "all"):
        m = res[scen]
        assert isinstance(m, dict)
        assert m["steps"] == 100 and m.get("plant", "mujoco") == "mujoco"
        assert np.isfinite(m["final_position_error_m"])
        assert np.isfinite(m["true_min_self_distance_m"])  # exact geometry, every step
        assert len(m["arm_limits"]["joint_names"]) == n_joints
    if "campaign" in res:
        c = res["campaign"]
        assert isinstance(c, dict) and c["episodes"] == 3


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_arm_every_stage_with_its_profile(arm: str, tmp_path: Path) -> None:
    from boundary_learn.robot import RobotProfile

    urdf, srdf, opts = ARMS[arm]
    prof = tmp_path / f"{arm}.toml"
    run("robot", "init", "--urdf", urdf, "--out", prof, *(["--srdf", srdf] if srdf else []),
        *opts)
    p = RobotProfile.load(prof)
    assert {"sa_floor", "reach_m", "start_self_margin_m"} <= set(p.campaign)
    info = json.loads(run("robot", "info", "--profile", prof, "--json").stdout)
    c = info["pair_counts"]
    assert c["disabled"] + c["allowed"] == c["total"] == len(info["collision_links"]) * (
        len(info["collision_links"]) - 1) // 2
    res = _stages(tmp_path, ["--profile", str(prof)], campaign=arm in CAMPAIGN_ARMS)
    _check(res, p.robot().n_joints)
    if "campaign" in res:
        print(arm, "campaign", json.dumps(res["campaign"]))


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_arm_with_its_urdf_alone(arm: str, tmp_path: Path) -> None:
    """``--urdf`` (and the arm's own ``--srdf``, if it has one) on every stage: the pairs the
    sampler computes are the ones training records and simulation loads (xArm7 before: simulate
    refused the model it had just trained)."""
    urdf, srdf, _ = ARMS[arm]
    args = ["--urdf", str(urdf), *(["--srdf", str(srdf)] if srdf else [])]
    run("sample", "self-collision", *args, "--n", 1000, "--strategy", "uniform", "--seed", 0,
        "--workers", 1, "--out", tmp_path / "sca")
    run("train", "sca", "--data", tmp_path / "sca", "--out", tmp_path / "sca.npz", "--arch",
        "8", "--epochs", 1, *args)
    m = json.loads((tmp_path / "sca" / "manifest.json").read_text())["robot"]
    from boundary_learn.robot import RobotProfile

    prof = RobotProfile.from_urdf(urdf, srdf)
    assert m["pair_set_sha256"] == prof.robot().pair_set_sha256
    run("simulate", "--scenario", "sca-jl", *args, "--sca-model", tmp_path / "sca.npz",
        "--duration", 0.05, "--no-plots", "--out", tmp_path / "sim")
    assert json.loads((tmp_path / "sim" / "metrics.json").read_text())["steps"] == 50


def test_xarm7_urdf_alone_pairs_agree(tmp_path: Path) -> None:
    """The issue's xArm7 case: ``--urdf`` alone (no SRDF) through sample → train → simulate."""
    urdf = _R / "xarm_description/urdf/xarm7.urdf"
    run("sample", "self-collision", "--urdf", urdf, "--n", 600, "--strategy", "uniform",
        "--seed", 0, "--workers", 1, "--out", tmp_path / "sca")
    run("train", "sca", "--data", tmp_path / "sca", "--out", tmp_path / "sca.npz", "--arch",
        "8", "--epochs", 1, "--urdf", urdf)
    run("simulate", "--scenario", "sca-jl", "--urdf", urdf, "--sca-model", tmp_path / "sca.npz",
        "--duration", 0.05, "--no-plots", "--out", tmp_path / "sim")


SIGN_ARMS = {
    "panda": None, "ur5": None,
    "kinova": (_R / "kinova_description/robots/kinova.urdf",
               _R / "kinova_description/srdf/kinova.srdf", {}),
    "xarm7": (_R / "xarm_description/urdf/xarm7.urdf", _R / "xarm_description/srdf/xarm7.srdf",
              {}),
    "z1": (_R / "z1_description/urdf/z1.urdf", _R / "z1_description/srdf/z1.srdf", {}),
    "so100": (_R / "so_arm_description/urdf/so100.urdf", None, {}),
    "tiago": (ARMS["tiago"][0], None, {"wheel_left_joint": 0.0, "wheel_right_joint": 0.0,
                                       "head_1_joint": 0.0, "head_2_joint": 0.0}),
    "ur10": (ARMS["ur10"][0], None, {}),
    "so101": (ARMS["so101"][0], None, {"gripper": 0.0}),
    "baxter": (ARMS["baxter"][0], ARMS["baxter"][1], {}),
}


@pytest.mark.parametrize("arm", sorted(SIGN_ARMS))
def test_signed_distance_sign_is_the_mesh_label(arm: str) -> None:
    """On every bundled and tested arm the sign of the signed self distance equals the mesh
    collision label on >= 99.9 % of uniform samples (hulls of non-convex links overlap where the
    meshes are apart: those pairs are measured on the meshes)."""
    from boundary_learn.robot import RobotModel
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    spec = SIGN_ARMS[arm]
    if spec is None:
        m = RobotModel.from_preset(arm)
    else:
        urdf, srdf, locks = spec
        m = RobotModel.from_urdf(urdf, srdf, locked_joints=locks)
    q = m.sample_uniform(np.random.default_rng(11), 1000)
    hit = SelfCollisionLabeler(m, "mesh").collided(q)
    d = SelfCollisionLabeler(m, "convex").min_distance(q)
    agree = float(np.mean((d > 0) == ~hit))
    print(f"{arm}: sign agreement {100 * agree:.2f} % ({hit.mean():.3f} collided)")
    assert agree >= 0.999

"""Robot intake that generalises (issue 21): locked joints checked against their limits and
type, MuJoCo-rejected inertias repaired, mimic joints in every back-end, the computed pair set
shared by every stage, signed distances whose sign is the mesh collision label, and campaign
starts that fail with one line."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.errors import BoundaryLearnError, ConfigError, RobotModelError
from boundary_learn.robot import RobotModel, RobotProfile
from boundary_learn.robot.assets import example_robot_data_root
from boundary_learn_cli.main import app

_R = example_robot_data_root() / "robots"
UR10 = _R / "ur_description/urdf/ur10_joint_limited_robot.urdf"
SO101 = _R / "so_arm_description/urdf/so101.urdf"
BAXTER = _R / "baxter_description/urdf/baxter.urdf"
BAXTER_SRDF = _R / "baxter_description/srdf/baxter_manipulation.srdf"
TIAGO = _R / "tiago_description/robots/tiago_no_hand.urdf"


def cli(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


# ------------------------------------------------------------------------------ locked joints
@pytest.mark.parametrize("lock, needle", [
    ("elbow_joint=9.0", "outside the joint's limits"),  # UR10 limits ±π
    ("ee_fixed_joint=0", "not a movable joint"),         # a fixed joint
    ("nope_joint=0", "not in the URDF"),
])
def test_locks_outside_limits_or_on_fixed_joints_are_refused(lock, needle, tmp_path):
    out = tmp_path / "p.toml"
    r = cli("robot", "init", "--urdf", UR10, "--lock", lock, "--out", out, "--samples", 50)
    assert r.exit_code == 2 and needle in r.output and "Traceback" not in r.output
    assert not out.exists() and not out.with_suffix(".srdf").exists()


def test_lock_given_twice_is_refused(tmp_path):
    out = tmp_path / "p.toml"
    r = cli("robot", "init", "--urdf", UR10, "--lock", "elbow_joint=0", "--lock",
            "elbow_joint=0.5", "--out", out)
    assert r.exit_code == 2 and "given twice" in r.output and not out.exists()


def test_profile_lock_value_must_be_a_number(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(f'name = "ur10"\nurdf = "{UR10}"\n[locked_joints]\nwrist_3_joint = "zero"\n')
    with pytest.raises(ConfigError, match=r"locked_joints\.wrist_3_joint must be a finite number"):
        RobotProfile.load(p)
    p.write_text(f'name = "ur10"\nurdf = "{UR10}"\n[locked_joints]\nwrist_3_joint = 7.0\n')
    with pytest.raises(RobotModelError, match="outside its limits"):
        RobotProfile.load(p).robot()


def test_mimic_lock_follows_its_master():
    with pytest.raises(RobotModelError, match="lock l_gripper_l_finger_joint instead"):
        RobotModel.from_urdf(BAXTER, BAXTER_SRDF, locked_joints={"l_gripper_r_finger_joint": 0})
    locks = {"l_gripper_l_finger_joint": 0.01, "l_gripper_r_finger_joint": -0.01}
    m = RobotModel.from_urdf(BAXTER, BAXTER_SRDF, locked_joints=locks)
    assert "l_gripper_l_finger_joint" not in m.joint_names


# ------------------------------------------------------------------------------ MuJoCo plant
def test_tiago_inertias_are_repaired_with_one_warning():
    """TIAGo's base_antenna_left_link has a negative principal moment (MuJoCo: "inertia must
    have positive eigenvalues"), arm_1_link meets A + B ≥ C by 2e-12 only: both repaired, one
    warning, the plant builds and agrees with the toolkit's FK."""
    import mujoco

    from boundary_learn.simulation.plant import MuJoCoPlant

    locks = {"wheel_left_joint": 0.0, "wheel_right_joint": 0.0, "head_1_joint": 0.3,
             "head_2_joint": -0.2}
    m = RobotModel.from_urdf(TIAGO, locked_joints=locks)
    with pytest.warns(UserWarning, match="base_antenna_left_link") as rec:
        plant = MuJoCoPlant(m)
    assert len([w for w in rec if "inertias MuJoCo rejects" in str(w.message)]) == 1
    q = m.sample_uniform(np.random.default_rng(0), 1)[0]
    plant.reset(q)
    for link in (m.end_effector, "head_2_link"):  # head locked at a non-zero angle
        b = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, link)
        np.testing.assert_allclose(plant.data.xpos[b], m.fk(q, [link])[0][:3, 3], atol=1e-9)


def test_baxter_mimic_joints_in_pinocchio_and_mujoco():
    """Baxter: q holds one finger joint per gripper (the other mimics it); Pinocchio and MuJoCo
    agree with the toolkit's FK on the mimic fingers and with each other on H(q)."""
    import mujoco
    import pinocchio as pin

    from boundary_learn.control import PinocchioDynamics
    from boundary_learn.simulation.plant import MuJoCoPlant

    m = RobotModel.from_urdf(BAXTER, BAXTER_SRDF)
    assert m.n_joints == 17 and "l_gripper_r_finger_joint" not in m.joint_names
    dyn = PinocchioDynamics.from_robot(m)
    assert dyn.joint_names == m.joint_names and dyn.n == 17
    plant = MuJoCoPlant(m)
    q = m.sample_uniform(np.random.default_rng(3), 1)[0]
    plant.reset(q)
    np.testing.assert_allclose(plant.q, q)
    pin.framesForwardKinematics(dyn.model, dyn.data, dyn.pin_q(q))
    for link in ("l_gripper_r_finger", "r_gripper_r_finger_tip"):
        want = m.fk(q, [link])[0][:3, 3]
        b = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, link)
        np.testing.assert_allclose(plant.data.xpos[b], want, atol=1e-9)
        np.testing.assert_allclose(dyn.data.oMf[dyn.model.getFrameId(link)].translation, want,
                                   atol=1e-9)
    st = dyn.compute(q, np.zeros(17))
    np.testing.assert_allclose(plant.mass_matrix(), st.H, atol=1e-6)
    # J from the projection equals finite differences of the EE position
    dq = np.random.default_rng(4).normal(size=17)
    fd = (dyn.frame_position(q + 1e-6 * dq) - dyn.frame_position(q - 1e-6 * dq)) / 2e-6
    np.testing.assert_allclose(st.J @ dq, fd, atol=1e-7)


# ------------------------------------------------------------------------------ pairs
def test_robot_info_pair_counts_add_up():
    r = cli("robot", "info", "--urdf", BAXTER, "--srdf", BAXTER_SRDF)
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "666 total" in text
    n_allowed = len(RobotModel.from_urdf(BAXTER, BAXTER_SRDF).allowed_pairs)
    assert f"{666 - n_allowed} disabled, {n_allowed} allowed" in text
    assert "further SRDF entries name links without collision geometry" in text


@pytest.mark.slow  # the SO-101's pairs: 10 000 samples of its heavy meshes, ~1–2 min
def test_computed_pairs_are_cached_and_shared(tmp_path, monkeypatch):
    """--urdf alone: every stage loads the same computed pair set (deterministic, cached by
    content); a second load reads the cache."""
    from boundary_learn.intake.pairs import computed_pairs_srdf

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    p = RobotProfile.from_urdf(SO101)
    a = p.robot()
    srdf = Path(str(a.srdf_path))
    assert srdf.parent == tmp_path / "boundary_learn" / "pairs"
    mtime = srdf.stat().st_mtime_ns
    b = RobotProfile.from_urdf(SO101).robot()
    assert b.pair_set_sha256 == a.pair_set_sha256 and srdf.stat().st_mtime_ns == mtime
    assert computed_pairs_srdf(p.spec()) == srdf
    assert ET.parse(srdf).getroot().get("name") == a.name


def test_signed_distance_sign_is_the_mesh_label_on_the_ur10():
    """UR10 (convex hulls of non-convex links: 19 % of mesh-free poses had a negative hull
    distance, to −3 cm): the sign of the signed distance equals the mesh collision label."""
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    m = RobotModel.from_urdf(UR10)
    q = m.sample_uniform(np.random.default_rng(0), 300)
    hit = SelfCollisionLabeler(m, "mesh").collided(q)
    d = SelfCollisionLabeler(m, "convex").min_distance(q)
    assert 0.05 < hit.mean() < 0.5
    assert np.all((d > 0) == ~hit)


# ------------------------------------------------------------------------------ campaign
def test_campaign_without_admissible_start_names_the_requirement(tmp_path):
    from boundary_learn.simulation.campaign import CampaignConfig, make_episode

    (tmp_path / "ur10.srdf").write_text('<robot name="ur10"/>\n')  # pairs: the intake's
    p = tmp_path / "ur10.toml"
    p.write_text(f'name = "ur10"\nurdf = "{UR10}"\nsrdf = "ur10.srdf"\n'
                 '[campaign]\nsa_floor = 5.0\n')
    cfg = CampaignConfig(episodes=1, profile=str(p), start_in_safe_set=False)
    with pytest.raises(BoundaryLearnError, match=r"manipulability floor.*lower sa_floor"):
        make_episode(cfg, 0)


def test_profile_campaign_table_is_checked(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text(f'name = "so101"\nurdf = "{SO101}"\n[campaign]\nsa_flor = 0.1\n')
    with pytest.raises(ConfigError, match="unknown key 'sa_flor'"):
        RobotProfile.load(p)
    p.write_text(f'name = "so101"\nurdf = "{SO101}"\n[campaign]\nsphere_radius_m = 0.1\n')
    with pytest.raises(ConfigError, match=r"campaign.sphere_radius_m must be \[min, max\]"):
        RobotProfile.load(p)

"""Robot profiles: TOML round trip, bad files, CLI option resolution, ``robot init``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.errors import ConfigError, OutputExistsError, RobotModelError
from boundary_learn.robot.assets import example_robot_data_root
from boundary_learn.robot.profile import (
    MODEL_KINDS,
    RobotProfile,
    bundled_profiles,
    resolve_profile,
)
from boundary_learn_cli._common import profile_from_options, robot_from_options
from boundary_learn_cli.main import app

runner = CliRunner()
ROBOTS = ["panda", "ur5"]
ERD = example_robot_data_root()
UR5_URDF = ERD / "robots/ur_description/urdf/ur5_robot.urdf"
KINOVA_URDF = ERD / "robots/kinova_description/robots/kinova.urdf"


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args], env={"COLUMNS": "200"})


def one_error_line(r, needle: str) -> str:
    assert "Traceback" not in r.output, r.output
    assert r.exit_code == 2, (r.exit_code, r.output)
    errs = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errs) == 1, r.stderr
    for w in needle.split("|"):
        assert w.lower() in errs[0].lower(), (w, errs[0])
    return errs[0]


# ------------------------------------------------------------------------------ round trip
def test_bundled_profiles_listed():
    assert {"panda", "ur5"} <= set(bundled_profiles())


@pytest.mark.parametrize("name", ROBOTS)
def test_round_trip_to_toml_load(name, tmp_path, request):
    p = RobotProfile.bundled(name)
    f = tmp_path / f"{name}.toml"
    f.write_text(p.to_toml())
    q = RobotProfile.load(f)
    assert q.to_dict() == p.to_dict()
    assert q.sha256() == p.sha256()
    assert q.source == f.resolve()
    # The same robot, limits, home and model files come out of the copy.
    robot = request.getfixturevalue(name)
    rq = q.robot()
    assert rq.identity() == robot.identity()
    np.testing.assert_array_equal(q.home_q(rq), p.home_q(robot))
    assert q.arm_limits(rq).to_dict() == p.arm_limits(robot).to_dict()
    assert [q.model_file(k) for k in MODEL_KINDS] == [p.model_file(k) for k in MODEL_KINDS]
    assert q.scenarios == p.scenarios and q.sphere_links == p.sphere_links
    # save() refuses to overwrite without force, and replaces with it.
    with pytest.raises(OutputExistsError):
        q.save(f)
    q.save(f, force=True)
    assert RobotProfile.load(f).to_dict() == p.to_dict()


@pytest.mark.parametrize("name", ROBOTS)
def test_profile_facts_are_consistent_with_the_robot(name, request):
    p = RobotProfile.bundled(name)
    robot = request.getfixturevalue(name)
    home = p.home_q(robot)
    assert home.shape == (robot.n_joints,)
    assert np.all(home >= robot.lower) and np.all(home <= robot.upper)
    lim = p.arm_limits(robot)
    assert lim.joint_names == tuple(robot.joint_names)
    assert np.all(np.isfinite(lim.velocity)) and np.all(np.isfinite(lim.torque))
    assert robot.end_effector == p.end_effector
    assert set(p.sphere_links or ()) <= set(robot.collision_links)
    assert p.model_file("sca").startswith(name)


# ------------------------------------------------------------------------------ bad files
BASE = 'name = "x"\nurdf = "erd:robots/ur_description/urdf/ur5_robot.urdf"\n'
BAD = [
    ("not-toml", "name = \n", "not valid TOML"),
    ("binary", None, "not valid TOML"),
    ("no-name", 'urdf = "a.urdf"\n', "'name'"),
    ("no-urdf", 'name = "x"\n', "'urdf'"),
    ("unknown-key", BASE + "colour = 3\n", "colour"),
    ("unknown-limit", BASE + "[limits]\nspeed = [1.0]\n", "speed"),
    ("negative-limit", BASE + "[limits]\nvelocity = [1.0, -2.0]\n", "limits.velocity"),
    ("limit-not-list", BASE + '[limits]\ntorque = "lots"\n', "limits.torque"),
    ("home-not-list", BASE + 'home = "up"\n', "home"),
    ("model-kind", BASE + '[models]\nsvm = "a.npz"\n', "svm"),
    ("model-name", BASE + '[models]\nsca = "dir/a.pt"\n', "models.sca"),
    ("scenario-key", BASE + "[scenarios.sca-jl]\nspeed = 1.0\n", "scenarios.sca-jl|speed"),
    ("scenario-vec", BASE + "[scenarios.sca-jl]\nx_star = [1.0, 2.0]\n",
     "scenarios.sca-jl.x_star"),
    ("obstacle-radius", BASE + "[scenarios.all]\nobstacles = [[0.1, 0.2, 0.3, -1.0]]\n",
     "scenarios.all.obstacles"),
    ("sphere-links", BASE + "[jsdf]\nsphere_links = 3\n", "jsdf.sphere_links"),
    ("locked-joints", BASE + "locked_joints = 3\n", "locked_joints"),
]


@pytest.mark.parametrize(("case", "text", "key"), BAD, ids=[b[0] for b in BAD])
def test_bad_profile_file_names_file_and_key(case, text, key, tmp_path):
    f = tmp_path / f"bad-{case}.toml"
    if text is None:
        f.write_bytes(b"\xff\xfe\x00garbage")
    else:
        f.write_text(text)
    with pytest.raises(ConfigError) as e:
        RobotProfile.load(f)
    msg = str(e.value)
    assert f.name in msg and "\n" not in msg
    for k in key.split("|"):
        assert k in msg, (k, msg)


@pytest.mark.parametrize("name", ROBOTS)
def test_profile_values_checked_against_the_robot(name, tmp_path, request):
    robot = request.getfixturevalue(name)
    n = robot.n_joints
    f = tmp_path / "p.toml"
    urdf = RobotProfile.bundled(name).urdf
    f.write_text(f'name = "{name}"\nurdf = "{urdf}"\nhome = {[0.0] * (n + 1)}\n'
                 f"[limits]\nvelocity = {[1.0] * (n - 1)}\n")
    p = RobotProfile.load(f)
    with pytest.raises(ConfigError, match=f"home has {n + 1} values"):
        p.home_q(robot)
    with pytest.raises(ConfigError, match=f"limits.velocity has {n - 1} values"):
        p.arm_limits(robot)
    f.write_text(f'name = "{name}"\nurdf = "{urdf}"\nhome = {[100.0] * n}\n')
    with pytest.raises(ConfigError, match="outside the joint limits"):
        RobotProfile.load(f).home_q(robot)
    # No home: the middle of the joint range.
    f.write_text(f'name = "{name}"\nurdf = "{urdf}"\n')
    np.testing.assert_allclose(RobotProfile.load(f).home_q(robot),
                               0.5 * (robot.lower + robot.upper))


def test_missing_profile_file(tmp_path):
    with pytest.raises(ConfigError, match=r"none\.toml not found"):
        RobotProfile.load(tmp_path / "none.toml")


# ------------------------------------------------------------------------------ resolution
def test_resolve_profile_precedence(tmp_path):
    f = tmp_path / "u.toml"
    RobotProfile.bundled("ur5").save(f)
    assert resolve_profile().name == "panda"
    assert resolve_profile("ur5").name == "ur5"
    # --profile wins over --robot (the library's precedence; the CLI refuses the combination).
    assert resolve_profile("panda", profile=f).name == "ur5"
    assert resolve_profile("panda", profile=f).source == f.resolve()
    # --urdf wins over --robot: a profile built from the URDF alone.
    p = resolve_profile("panda", urdf=UR5_URDF)
    assert p.urdf == str(UR5_URDF.resolve()) and p.srdf is None and p.home is None
    # --srdf replaces the chosen profile's SRDF.
    srdf = tmp_path / "x.srdf"
    srdf.write_text('<robot name="ur5"/>')
    assert resolve_profile("ur5", srdf=srdf).srdf_path == srdf.resolve()
    assert resolve_profile(profile=f, srdf=srdf).srdf_path == srdf.resolve()
    with pytest.raises(ConfigError, match="not both"):
        resolve_profile(profile=f, urdf=UR5_URDF)
    with pytest.raises(RobotModelError, match="unknown robot 'r2d2'"):
        resolve_profile("r2d2")


def test_cli_resolver_refuses_conflicts_and_reads_once(tmp_path):
    f = tmp_path / "u.toml"
    RobotProfile.bundled("ur5").save(f)
    for args in (("panda", f, None), ("panda", None, UR5_URDF), (None, f, UR5_URDF)):
        with pytest.raises(ConfigError, match="give one of --robot"):
            profile_from_options(*args, None)
    prof, m = robot_from_options(None, f, None, None)
    assert prof.name == m.name == "ur5" and m.n_joints == 6
    prof, m = robot_from_options(None, None, UR5_URDF, None)
    # --urdf alone: the pairs computed from the geometry (cached, shared by every stage)
    from boundary_learn.intake.pairs import pairs_cache_dir

    assert prof.name == m.name == "ur5" and prof.srdf is None
    assert m.srdf_path is not None and m.srdf_path.parent == pairs_cache_dir().resolve()
    assert robot_from_options(None, None, UR5_URDF, None)[1].pair_set_sha256 == m.pair_set_sha256
    assert profile_from_options(None, None, None, None).name == "panda"
    with pytest.raises(RobotModelError, match="URDF file not found"):
        profile_from_options(None, None, tmp_path / "none.urdf", None)
    with pytest.raises(RobotModelError, match="SRDF file not found"):
        profile_from_options("ur5", None, None, tmp_path / "none.srdf")


# ------------------------------------------------------------------------------ robot init
def _init(tmp_path: Path, urdf: Path, name: str, *extra: str) -> tuple[Path, str]:
    out = tmp_path / f"{name}.toml"
    r = run("robot", "init", "--urdf", urdf, "--out", out, "--samples", "150", *extra)
    assert r.exit_code == 0, r.output
    return out, r.output


def test_robot_init_ur5(tmp_path, ur5):
    out, text = _init(tmp_path, UR5_URDF, "ur5")
    srdf = out.with_suffix(".srdf")
    assert srdf.is_file() and "disable_collisions" in srdf.read_text()
    p = RobotProfile.load(out)
    # Paths inside example-robot-data are written as erd:, the computed SRDF beside the file.
    assert p.urdf == "erd:robots/ur_description/urdf/ur5_robot.urdf" and p.srdf == "ur5.srdf"
    m = p.robot()
    assert m.urdf_sha256 == ur5.urdf_sha256 and m.joint_names == ur5.joint_names
    from boundary_learn.intake.arm_tables import choose_home
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    home = p.home_q(m)
    np.testing.assert_allclose(home, choose_home(m)[0], atol=1e-6)
    assert not SelfCollisionLabeler(m, "mesh").collided(home[None])[0]
    assert "the most manipulable" in text
    lim = p.arm_limits(m)
    np.testing.assert_allclose(lim.velocity, ur5.velocity, rtol=1e-6)
    np.testing.assert_allclose(lim.torque, ur5.effort, rtol=1e-6)
    assert math.isinf(lim.acceleration[0]) and "URDF ur5_robot.urdf" in lim.source
    assert p.model_file("sca") == "ur5_sca.npz" and p.model_file("jsdf_control") == "ur5_jsdf.npz"
    # Sphere bodies: the collision links that move (not the base).
    assert "base_link" not in (p.sphere_links or ()) and "wrist_3_link" in (p.sphere_links or ())
    assert "ee_link — wrist_3_link" in text and "rigidly attached" in text
    # The profile drives robot info.
    r = run("robot", "info", "--profile", out, "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["profile"]["source"] == str(out.resolve())
    assert info["profile"]["models"]["sca"] == "ur5_sca.npz"
    assert info["profile"]["home"] == pytest.approx(list(p.home_q(m)))
    assert info["srdf"] == str(srdf.resolve()) and info["always_colliding_allowed_pairs"] == {}
    # An existing profile is not replaced without --force; with it, it is.
    r = run("robot", "init", "--urdf", UR5_URDF, "--out", out, "--samples", "150")
    one_error_line(r, "already exists|--force")
    r = run("robot", "init", "--urdf", UR5_URDF, "--out", out, "--srdf", ur5.srdf_path,
            "--name", "myur5", "--end-effector", "tool0", "--force")
    assert r.exit_code == 0, r.output
    p2 = RobotProfile.load(out)
    assert p2.name == "myur5" and p2.end_effector == "tool0"
    assert p2.srdf_path == ur5.srdf_path and p2.model_file("sca") == "myur5_sca.npz"


def test_robot_init_kinova(tmp_path):
    out, text = _init(tmp_path, KINOVA_URDF, "kinova")
    assert "continuous joints" in text and "j2s6s200_joint_1" in text
    p = RobotProfile.load(out)
    m = p.robot()
    assert m.n_joints == 6 and p.end_effector == m.end_effector
    home = p.home_q(m)
    assert np.all(home >= m.lower) and np.all(home <= m.upper)
    r = run("robot", "info", "--profile", out)
    assert r.exit_code == 0, r.output
    assert "(continuous)" in r.stdout and "kinova_sca.npz" in r.stdout


def test_robot_init_bad_input(tmp_path):
    one_error_line(run("robot", "init", "--urdf", tmp_path / "none.urdf", "--out",
                       tmp_path / "a.toml"), "URDF file not found")
    one_error_line(run("robot", "init", "--urdf", UR5_URDF, "--out", tmp_path / "a.txt"),
                   "--out must name a .toml")
    one_error_line(run("robot", "init", "--urdf", UR5_URDF, "--out", tmp_path / "a.toml",
                       "--end-effector", "nose"), "--end-effector|nose")
    one_error_line(run("robot", "init", "--urdf", UR5_URDF, "--out", tmp_path / "a.toml",
                       "--lock", "elbow"), "--lock must be JOINT=VALUE")
    one_error_line(run("robot", "init", "--urdf", UR5_URDF, "--out", tmp_path / "a.toml",
                       "--lock", "elbow=0.1"), "locked joints not in the URDF|elbow")
    one_error_line(run("robot", "init", "--urdf", UR5_URDF, "--out", tmp_path / "a.toml",
                       "--srdf", tmp_path / "none.srdf"), "SRDF file not found")
    assert not (tmp_path / "a.toml").exists() and not (tmp_path / "a.srdf").exists()


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_choose_home_is_free_and_well_conditioned(name):
    """The home `robot init` writes: collision-free (exact meshes), inside the limits, and among
    the most manipulable poses (the middle of the joint range is often a stretched, singular
    one: Kinova MI ≈ 1e-14 m³)."""
    from boundary_learn.intake.arm_tables import choose_home
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    m = RobotProfile.bundled(name).robot()
    q, facts = choose_home(m, n_samples=512, seed=3)
    assert np.all(q > m.lower) and np.all(q < m.upper)
    assert not SelfCollisionLabeler(m, "mesh").collided(q[None])[0]
    assert facts["self_distance_m"] > 0 and facts["ee_height_m"] >= 0.1

    def mi(qq: np.ndarray) -> float:
        ee = [m.tree.link_index(m.end_effector)]
        J = np.empty((3, m.n_joints))
        for j in range(m.n_joints):
            d = np.zeros(m.n_joints)
            d[j] = 1e-6
            J[:, j] = (m.tree.forward((qq + d)[None], ee)[0, 0, :3, 3]
                       - m.tree.forward((qq - d)[None], ee)[0, 0, :3, 3]) / 2e-6
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))

    assert abs(mi(q) - facts["mi_m3"]) < 1e-6
    rng = np.random.default_rng(0)
    others = [mi(qq) for qq in m.sample_uniform(rng, 100)]
    assert facts["mi_m3"] >= np.percentile(others, 90)  # among the best-conditioned poses
    np.testing.assert_array_equal(q, choose_home(m, n_samples=512, seed=3)[0])  # seeded


def test_workspace_floor_is_measured_from_the_home_pose(panda):
    """A floor-mounted arm keeps the mounting plane as its floor; an arm whose home pose hangs
    below its base frame (the TALOS left arm, shoulder-mounted) gets a floor below that pose,
    so the campaign can start (it found no start pose above z = 0)."""
    from boundary_learn.intake.arm_tables import workspace_table
    from boundary_learn.robot import RobotModel, RobotProfile

    p = RobotProfile.bundled("panda")
    table, facts = workspace_table(panda, p.home_q(panda))
    assert table == {} and facts["home_lowest_point_m"] > 0
    urdf = ERD / "robots/talos_data/robots/talos_left_arm.urdf"
    if not urdf.is_file():
        pytest.skip("no TALOS arm in example-robot-data")
    arm = RobotModel.from_urdf(urdf)
    home = np.zeros(arm.n_joints)
    home[0] = 0.3  # within its limits (its first joint's range starts at 0)
    home = np.clip(home, arm.lower, arm.upper)
    table, facts = workspace_table(arm, home)
    assert facts["home_lowest_point_m"] < 0
    assert table["floor_z"] == pytest.approx(facts["home_lowest_point_m"] - 0.05, abs=1e-3)

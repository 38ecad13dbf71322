"""Simulation of the paper's experiments: MJCF generator, plants, scenarios (placed on each arm by
its profile) vs the paper's claims, outputs and CLI errors — parametrised over the Panda and the
UR5 where the thing tested depends on the robot. Short runs only (each scenario a second or two
of simulated time); the full-length runs are in ``boundary-learn report`` and the ``slow``
tests."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from boundary_learn_cli.commands.simulate import report as report_cmd
from boundary_learn_cli.commands.simulate import simulate as simulate_cmd

pytest.importorskip("mujoco")

REPO = Path(__file__).resolve().parents[1]
INTERIM_MODEL_DIR = Path("/work/data/interim")
ARMS = ("panda", "ur5")


def find_model_dir(arm: str = "panda") -> Path | None:
    """The folder the simulation tests take ``arm``'s learned models from (its profile's SCA
    and JSDF file names): the shipped ``models/`` if it holds both, else the interim models of
    the training machine, else None (the tests that need them are then skipped)."""
    from boundary_learn.robot.profile import RobotProfile

    prof = RobotProfile.bundled(arm)
    names = (prof.model_file("sca"), prof.model_file("jsdf"))
    for d in (REPO / "models", INTERIM_MODEL_DIR):
        if all((d / n).is_file() for n in names):
            return d
    return None


MODEL_DIRS = {a: find_model_dir(a) for a in ARMS}
MODEL_DIR = MODEL_DIRS["panda"]
needs_models = pytest.mark.skipif(MODEL_DIR is None, reason="no trained Panda models found")


def with_models(*arms: str) -> list:
    """pytest params over ``arms``, each skipped (naming the files) when its models are absent."""
    out = []
    for a in arms:
        marks = [pytest.mark.skipif(
            MODEL_DIRS[a] is None,
            reason=f"no trained {a} models (models/{a}_sca.npz and models/{a}_jsdf.npz)")]
        out.append(pytest.param(a, marks=marks, id=a))
    return out


@pytest.fixture(scope="module")
def tools():
    """{arm: (profile, robot, ground truth)}, built once per module."""
    from boundary_learn.robot.profile import RobotProfile
    from boundary_learn.simulation.ground_truth import GroundTruth

    out = {}
    for a in ARMS:
        prof = RobotProfile.bundled(a)
        robot = prof.robot()
        out[a] = (prof, robot, GroundTruth(robot))
    return out


@pytest.fixture(scope="module")
def gt(tools):
    return tools["panda"][2]


def _run(name, arm, tools, *, duration, constrained=True, **kw):
    from boundary_learn.simulation import get_scenario, simulate

    prof, robot, truth = tools[arm]
    s = get_scenario(name, prof, robot=robot).with_duration(duration)
    if not constrained:
        s = s.without_constraints()
    return simulate(s, model_dir=MODEL_DIRS[arm] or "models", robot=robot, profile=prof,
                    ground_truth=truth, **kw).metrics


# ---------------------------------------------------------------- MJCF generator and plants
def test_mjcf_excludes_joints_limits(arm):
    from boundary_learn.simulation.mjcf import build_mjcf

    _, robot = arm
    root = ET.fromstring(build_mjcf(robot, [([0.3, 0.0, 0.5], 0.1)]))
    excl = {tuple(sorted((e.get("body1"), e.get("body2")))) for e in root.iter("exclude")}
    assert excl == {tuple(sorted(p)) for p in robot.disabled_pairs}
    joints = [j for j in root.iter("joint") if j.get("type", "hinge") in ("hinge", "slide")]
    assert tuple(j.get("name") for j in joints) == tuple(robot.joint_names)
    rng = np.array([[float(v) for v in j.get("range").split()] for j in joints])
    # MuJoCo saves 6 significant digits (UR5: ±2π → ±6.28319, 4.7e-6 rad off)
    np.testing.assert_allclose(rng[:, 0], robot.lower, atol=1e-5)
    np.testing.assert_allclose(rng[:, 1], robot.upper, atol=1e-5)
    files = [m.get("file") for m in root.iter("mesh") if m.get("file")]
    assert files
    for f in files:  # collision STLs only, absolute paths
        assert Path(f).is_absolute() and Path(f).is_file() and f.endswith(".stl")
        assert "/collision/" in f
    assert [g.get("name") for g in root.iter("geom") if g.get("name")] == ["obstacle0"]
    assert root.find("option/flag").get("contact") == "disable"


def test_mujoco_fk_equals_robot_fk(arm, rng):
    import mujoco

    from boundary_learn.simulation.mjcf import load_mujoco_model

    _, robot = arm
    m = load_mujoco_model(robot)
    d = mujoco.MjData(m)
    assert m.nq == robot.n_joints
    links = [*robot.collision_links, robot.end_effector]
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in links]
    assert min(ids) >= 0
    for q in robot.sample_uniform(rng, 10):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        T = robot.fk(q, links)
        np.testing.assert_allclose(d.xpos[ids], T[:, :3, 3], atol=1e-6)
        np.testing.assert_allclose(d.xmat[ids].reshape(-1, 3, 3), T[:, :3, :3], atol=1e-6)


def test_mujoco_dynamics_match_pinocchio(arm, rng):
    from boundary_learn.control import PinocchioDynamics
    from boundary_learn.simulation.plant import MuJoCoPlant

    _, robot = arm
    plant = MuJoCoPlant(robot)
    dyn = PinocchioDynamics.from_robot(robot, second_order=False)
    for q in robot.sample_uniform(rng, 3):
        plant.reset(q)
        st = dyn.compute(q, np.zeros(robot.n_joints))
        np.testing.assert_allclose(plant.mass_matrix(), st.H, atol=2e-4, rtol=1e-3)
        np.testing.assert_allclose(plant.data.qfrc_bias, st.G, atol=2e-3, rtol=1e-3)


def test_plants_agree_on_ee_push(arm):
    """Gravity-compensated arm pushed at the EE: MuJoCo (xfrc_applied) vs Pinocchio ABA (JᵀF)."""
    from boundary_learn.control import PinocchioDynamics
    from boundary_learn.simulation.plant import make_plant

    prof, robot = arm
    home = prof.home_q(robot)
    dyn = PinocchioDynamics.from_robot(robot, second_order=False)
    qs = []
    for kind in ("mujoco", "pinocchio"):
        p = make_plant(kind, robot)
        p.reset(home)
        for _ in range(100):
            p.step(dyn.compute(p.q, p.dq).G, np.array([0.0, -10.0, 0.0]))
        qs.append(p.q)
    assert np.abs(qs[0] - home).max() > 1e-3  # the push moved it
    np.testing.assert_allclose(qs[0], qs[1], atol=2e-4)


def test_saturated_ds_is_conservative():
    from boundary_learn.simulation.ds import SaturatedLinearDS

    ds = SaturatedLinearDS([0.1, 0.2, 0.3], 50.0, 0.5)
    for x in ([0.1, 0.2, 0.305], [0.5, -0.2, 0.1]):
        x = np.array(x)
        g = np.array([(ds.potential(x + e) - ds.potential(x - e)) / 2e-7
                      for e in np.eye(3) * 1e-7])
        np.testing.assert_allclose(-g, ds.f(x), rtol=1e-5, atol=1e-6)
        assert np.linalg.norm(ds.f(x)) <= 0.5 + 1e-12


def test_force_schedule_and_random_pushes():
    from boundary_learn.simulation.scenarios import SCENARIO_TYPES, random_pushes

    f = SCENARIO_TYPES["eca-perturbed"].forces
    np.testing.assert_array_equal(f.at(0.5), [0, -10, 0])
    np.testing.assert_array_equal(f.at(0.8), [0, 0, 0])
    pushes = random_pushes(10.0, max_force=30.0, seed=3)
    assert len(pushes.pulses) >= 9
    for p in pushes.pulses:
        assert np.linalg.norm(p.force) <= 30.0 + 1e-9 and p.end > p.start


# ---------------------------------------------------------------- scenarios vs the paper
@pytest.mark.parametrize("arm", with_models(*ARMS))
def test_sca_jl_collides_without_c2_not_with(arm, tools):
    on = _run("sca-jl", arm, tools, duration=2.0)
    off = _run("sca-jl", arm, tools, duration=2.0, constrained=False)
    assert off["true_min_self_distance_m"] <= 0.0
    assert on["true_min_self_distance_m"] > 0.0
    assert on["joint_limit_violations"] == 0 and off["joint_limit_violations"] == 0
    assert on["min_h"]["self_collision"] is not None
    # without C2: joint limits and the arm's velocity/acceleration limits (where the profile
    # knows them: the UR5 has no published acceleration limit), nothing else
    known_acc = any(v is not None for v in off["arm_limits"]["acceleration_rad_s2"])
    assert set(off["min_h"]) == {"joint_limits", "joint_velocity"} | (
        {"joint_acceleration"} if known_acc else set())


@pytest.mark.parametrize("arm", with_models(*ARMS))
def test_eca_jl_keeps_its_radius(arm, tools):
    on = _run("eca-jl", arm, tools, duration=1.5)
    off = _run("eca-jl", arm, tools, duration=1.5, constrained=False)
    r = on["obstacles"][0]["radius_m"]
    assert on["true_min_obstacle_centre_distance_m"] >= r - 0.01
    assert off["true_min_obstacle_centre_distance_m"] < on["true_min_obstacle_centre_distance_m"]
    assert on["joint_limit_violations"] == 0
    assert on["final_position_error_m"] < 0.05


@pytest.mark.parametrize("arm", ARMS)
def test_sa_jl_keeps_manipulability(arm, tools):
    on = _run("sa-jl", arm, tools, duration=2.0)
    off = _run("sa-jl", arm, tools, duration=2.0, constrained=False)
    floor = on["eps"]["singularity"]
    assert floor == tools[arm][0].scenario_overrides("sa-jl")["sa_floor"]  # the profile's
    assert on["min_manipulability"] >= floor - 0.005
    assert off["min_manipulability"] < floor  # the target drives the arm to a singularity
    assert on["joint_limit_violations"] == 0 and on["qp_fallback_steps"] == 0
    assert on["robot"] == arm and len(on["arm_limits"]["velocity_rad_s"]) == tools[arm][1].n_joints


@pytest.mark.parametrize("arm", with_models(*ARMS))
def test_perturb_short_no_hard_violation_and_passive(arm, tools):
    m = _run("perturb", arm, tools, duration=2.0)
    assert m["max_external_force_N"] > 5.0
    assert 0 <= m["acceleration_reflex_steps_at_push_edges"] <= (
        m["reflex_steps_by_kind"]["acceleration"])
    assert m["true_min_self_distance_m"] > 0.0 and m["joint_limit_violations"] == 0
    assert m["passivity_min_balance_J"] is not None and m["passivity_min_balance_J"] >= -1e-3


@pytest.mark.slow
@pytest.mark.parametrize("arm", with_models(*ARMS))
def test_eca_perturbed_and_all(arm, tools):
    on = _run("eca-perturbed", arm, tools, duration=1.2)
    off = _run("eca-perturbed", arm, tools, duration=1.2, constrained=False)
    assert on["true_min_obstacle_centre_distance_m"] >= on["obstacles"][0]["radius_m"] - 0.01
    assert off["true_min_obstacle_centre_distance_m"] < on["true_min_obstacle_centre_distance_m"]
    a = _run("all", arm, tools, duration=2.0)
    assert a["final_position_error_m"] < 0.02
    assert a["true_min_self_distance_m"] > 0 and a["true_min_obstacle_clearance_m"] >= 0
    assert a["joint_limit_violations"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("arm", with_models(*ARMS))
def test_quick_report(tmp_path, arm):
    from boundary_learn.simulation.report import write_report

    s = write_report(tmp_path, MODEL_DIRS[arm], quick=True, profile=arm)
    assert s["robot"] == arm
    text = (tmp_path / "report.md").read_text()
    assert f"simulated experiments on {arm}" in text
    assert "| scenario | paper's claim | ours | result |" in text
    for name in ("sca-jl", "eca-jl", "eca-perturbed", "sa-jl", "all", "perturb"):
        assert (tmp_path / name / "distances.png").is_file()
        assert f"({name}/distances.png)" in text
    assert s["failed"] == 0, [c for c in s["claims"] if not c["passed"]]


@pytest.mark.parametrize("arm", ARMS)
def test_pinocchio_plant_runs(arm, tools):
    m = _run("sa-jl", arm, tools, duration=0.3, plant="pinocchio")
    assert m["plant"] == "pinocchio" and m["steps"] == 300


# ---------------------------------------------------------------- CLI: outputs and errors
@pytest.fixture(scope="module")
def app():
    a = typer.Typer()
    a.command("simulate")(simulate_cmd)
    a.command("report")(report_cmd)
    return a


def _cli(app, *args):
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "150"})


REQUIRED = ("steps", "duration_s", "final_position_error_m", "true_min_self_distance_m",
            "true_min_obstacle_clearance_m", "min_joint_limit_margin_rad", "min_manipulability",
            "min_h", "qp_fallback_steps", "passivity_min_balance_J", "control_step_median_us")


def test_cli_simulate_writes_outputs(app, tmp_path):
    r = _cli(app, "simulate", "--scenario", "sa-jl", "--duration", "0.2", "--out", str(tmp_path))
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "metrics.json").read_text())
    for k in REQUIRED:
        assert k in m
    assert m["steps"] == 200 and m["duration_s"] == pytest.approx(0.2)
    log = np.load(tmp_path / "log.npz")
    assert log["q"].shape == (21, 7) and "h_singularity" in log
    for kind in ("h", "distances", "manipulability", "energy", "force"):
        assert (tmp_path / f"{kind}.png").stat().st_size > 1000


def test_cli_gif_in_subprocess(tmp_path):
    """Offscreen GIF (needs MUJOCO_GL set before MuJoCo is imported: a fresh process)."""
    import subprocess
    import sys

    code = (
        "import typer, sys\n"
        "from boundary_learn_cli.commands.simulate import simulate\n"
        "a = typer.Typer(); a.command('simulate')(simulate); a.command('x')(lambda: None)\n"
        "a(sys.argv[1:])\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, "simulate", "--scenario", "sa-jl", "--duration", "0.2",
         "--no-plots", "--gif", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )
    if r.returncode != 0 and "offscreen rendering unavailable" in r.stderr + r.stdout:
        pytest.skip("no offscreen GL on this machine")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "run.gif").stat().st_size > 1000


def _assert_user_error(r, needle):
    assert r.exit_code != 0
    assert needle in r.output, r.output
    assert "Traceback" not in r.output


def test_cli_unknown_scenario(app, tmp_path):
    r = _cli(app, "simulate", "--scenario", "nope", "--out", str(tmp_path))
    _assert_user_error(r, "unknown scenario 'nope'")


def test_cli_bad_duration(app, tmp_path):
    r = _cli(app, "simulate", "--scenario", "sa-jl", "--duration", "-1", "--out", str(tmp_path))
    _assert_user_error(r, "--duration must be > 0")
    r = _cli(app, "simulate", "--scenario", "sa-jl", "--max-speed", "0", "--out", str(tmp_path))
    _assert_user_error(r, "--max-speed must be > 0")
    r = _cli(app, "simulate", "--scenario", "sca-jl", "--sca-form", "x", "--out", str(tmp_path))
    _assert_user_error(r, "unknown SCA form 'x'")
    r = _cli(app, "simulate", "--scenario", "sa-jl", "--plant", "x", "--out", str(tmp_path))
    _assert_user_error(r, "unknown plant 'x'")


def test_cli_missing_model_file(app, tmp_path):
    # a --model-dir that is not a folder is a one-line error (an empty folder falls back to the
    # bundled models; a robot without models: test_cli_profile_... "myarm_sca.npz not found")
    r = _cli(app, "simulate", "--scenario", "sca-jl", "--model-dir", str(tmp_path / "empty"),
             "--out", str(tmp_path / "o"))
    _assert_user_error(r, "--model-dir")
    r = _cli(app, "report", "--quick", "--model-dir", str(tmp_path / "empty"),
             "--out", str(tmp_path / "o2"))
    _assert_user_error(r, "not found")


@needs_models
def test_cli_model_for_other_robot(app, tmp_path, tools):
    """A 7-DoF model made from another URDF (hash differs) and a UR5 model: one-line errors."""
    from boundary_learn.export.modelfile import read_model_file, write_model_file

    panda, ur5 = tools["panda"][1], tools["ur5"][1]
    meta, arrays = read_model_file(MODEL_DIR / "panda_sca.npz")
    for robot_id, needle in (
        (dict(panda.identity(), name="fr3", urdf_sha256="0" * 64), "trained for robot 'fr3'"),
        (ur5.identity(), "error:"),
    ):
        d = tmp_path / robot_id["name"]
        d.mkdir()
        write_model_file(d / "panda_sca.npz", arrays, dict(meta, robot=robot_id))
        r = _cli(app, "simulate", "--scenario", "sca-jl", "--model-dir", str(d),
                 "--out", str(tmp_path / "o"))
        _assert_user_error(r, needle)
        assert r.output.count("error:") == 1  # one message (rich may wrap it)


# ---------------------------------------------------------------- what a real arm would refuse
def test_arm_limit_checks_count_every_kind():
    from boundary_learn.robot.limits import ArmLimits
    from boundary_learn.simulation.runner import arm_limit_checks

    lim = ArmLimits(("a", "b"), np.array([2.0, 1.0]), np.array([10.0, 10.0]),
                    np.array([1e3, 1e3]), np.array([5.0, 5.0]), np.array([1000.0, 1000.0]))
    dt = 1e-3
    N = 6
    q = np.zeros((N + 1, 2))
    dq = np.zeros((N + 1, 2))
    tau = np.zeros((N, 2))
    q[3, 0] = 1.5  # position beyond upper = 1
    dq[2, 1] = 1.5  # 1.5× the velocity limit of joint b; q̈ = 1500 at steps 2 and 3
    tau[4, 0] = 0.5  # rate 500 N·m/s from tau_hold 0: fine
    tau[5, 0] = 5.0  # torque at its limit (not over); rate 4500 N·m/s: over
    m = arm_limit_checks(q, dq, tau, np.zeros(2), lim, np.array([-1.0, -1.0]),
                         np.array([1.0, 1.0]), dt)
    assert m["max_joint_speed_ratio"] == pytest.approx(1.5)
    assert m["max_joint_acceleration_ratio"] == pytest.approx(150.0)
    assert m["max_torque_ratio"] == pytest.approx(1.0)
    assert m["max_torque_rate_Nm_s"] == pytest.approx(4500.0)
    assert m["max_torque_rate_ratio"] == pytest.approx(4.5)
    assert m["reflex_steps_by_kind"] == {"position": 1, "velocity": 1, "acceleration": 2,
                                         "torque": 0, "torque_rate": 1}
    assert m["reflex_steps"] == 3  # steps 2 (vel, acc), 3 (pos, acc), 5 (rate)
    np.testing.assert_allclose(m["_torque_rate_Nm_s"], [0, 0, 0, 0, 0, 500, 4500])
    np.testing.assert_array_equal(m["_acceleration_excess"],
                                  [False, False, True, True, False, False, False])


def test_after_force_change_marks_the_steps_a_push_edge_reaches():
    from boundary_learn.simulation.runner import after_force_change

    f = np.zeros((12, 3))
    f[3:7, 1] = 20.0  # on at step 3, off at step 7
    np.testing.assert_array_equal(
        np.flatnonzero(after_force_change(f, 2)), [4, 5, 8, 9])
    assert not after_force_change(np.ones((5, 3)), 3).any()  # constant force: no edge


@needs_models
def test_metrics_have_per_step_limit_checks(tools):
    m = _run("sca-jl", "panda", tools, duration=0.3)
    for k in ("max_joint_speed_ratio", "max_joint_acceleration_ratio", "max_torque_ratio",
              "max_torque_rate_Nm_s", "max_torque_rate_ratio", "reflex_steps",
              "true_self_collision_steps", "true_sphere_penetration_steps", "settled",
              "qp_fallback_steps"):
        assert k in m
    assert set(m["reflex_steps_by_kind"]) == {"position", "velocity", "acceleration", "torque",
                                              "torque_rate"}
    assert m["settled"] is False  # 0.3 s after the start it is still moving
    assert sum(m["fallback_steps_by_level"].values()) == m["qp_fallback_steps"]


# ---------------------------------------------------------------- scenarios from the profile
#: The Panda setup of the paper's experiments as run before the profiles (pinned: x*, x0,
#: spheres (centre, radius), C4 floor, damping; q0 is the ready pose).
PANDA_SETUP = {
    "sca-jl": ((0.0, 0.0, 0.3), None, (), 0.1, 80.0),
    "eca-jl": ((-0.25, -0.35, 0.5), None, (((0.35, -0.15, 0.7), 0.1),), 0.1, 80.0),
    "eca-perturbed": ((0.7, 0.0, 0.5), (0.7, 0.0, 0.5), (((0.25, -0.25, 0.6), 0.1),), 0.1,
                      10.0),
    "sa-jl": ((-0.6, 0.0, 0.4), (0.5, 0.0, 0.4), (), 0.1, 80.0),
    "all": ((0.0, -0.5, 0.3), None, (((0.25, -0.25, 0.3), 0.1),), 0.05, 80.0),
    "perturb": ((0.0, -0.5, 0.3), None, (((0.25, -0.25, 0.3), 0.1),), 0.05, 20.0),
}


def test_panda_scenarios_are_the_papers_setup(tools):
    from boundary_learn.simulation.scenarios import SCENARIO_NAMES, scenarios_for

    prof, robot, _ = tools["panda"]
    sc = scenarios_for(prof, robot=robot)
    assert tuple(sc) == SCENARIO_NAMES == tuple(PANDA_SETUP)
    for name, (x_star, x0, obstacles, floor, damping) in PANDA_SETUP.items():
        s = sc[name]
        assert (s.x_star, s.x0, s.obstacles, s.sa_floor, s.damping) == (
            x_star, x0, obstacles, floor, damping), name
        assert s.q0 == (0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398)
        assert s.robot == "panda"
    assert sc["perturb"].forces.pulses and not sc["all"].forces.pulses


@pytest.mark.parametrize("arm", ARMS)
def test_scenarios_start_at_the_profiles_home(arm, tools):
    from boundary_learn.simulation.scenarios import scenarios_for

    prof, robot, _ = tools[arm]
    for s in scenarios_for(prof, robot=robot).values():
        assert len(s.q0) == robot.n_joints
        np.testing.assert_array_equal(s.q0, prof.home_q(robot))
        assert prof.scenario_overrides(s.name), f"{arm} has no [scenarios.{s.name}] table"
        assert s.x_star == prof.scenario_overrides(s.name)["x_star"]


@pytest.mark.parametrize("arm", ARMS)
def test_default_geometry_for_an_arm_without_tables(arm, tools):
    """A profile without [scenarios.*] (e.g. from `robot init`) gets geometry derived from the
    home pose: x* of sca-jl on the base axis, spheres 10 cm, C4 floor half the home MI."""
    import dataclasses

    from boundary_learn.control import PinocchioDynamics, manipulability
    from boundary_learn.simulation.scenarios import get_scenario

    prof, robot, _ = tools[arm]
    bare = dataclasses.replace(prof, scenarios={})
    home = prof.home_q(robot)
    p = robot.fk(home, [robot.end_effector])[0][:3, 3]
    sca = get_scenario("sca-jl", bare, robot=robot)
    assert sca.x_star[:2] == (0.0, 0.0) and sca.x_star[2] == pytest.approx(p[2] / 2)
    eca = get_scenario("eca-jl", bare, robot=robot)
    np.testing.assert_allclose(eca.x_star, [p[1], -p[0], p[2]], atol=1e-12)
    (c, r), = eca.obstacles
    assert r == 0.1
    np.testing.assert_allclose(c, 0.5 * (p + np.array(eca.x_star)) + [0, 0, 0.06], atol=1e-12)
    sa = get_scenario("sa-jl", bare, robot=robot)
    mi = manipulability(PinocchioDynamics.from_robot(robot).frame_jacobian(home)[:3])
    assert sa.x0 == pytest.approx(tuple(p))
    assert 0 < sa.sa_floor <= 0.5 * mi + 1e-15


def test_profile_table_errors_are_one_line(tools):
    import dataclasses

    from boundary_learn.errors import ConfigError
    from boundary_learn.simulation.scenarios import get_scenario

    prof, robot, _ = tools["ur5"]
    no_sphere = dataclasses.replace(prof, scenarios={"eca-jl": {"x_star": (0.1, -0.4, 0.4)}})
    with pytest.raises(ConfigError, match=r"\[scenarios.eca-jl\] has no obstacles"):
        get_scenario("eca-jl", no_sphere, robot=robot)
    bad_q0 = dataclasses.replace(prof, scenarios={"sa-jl": {"x_star": (0.1, 0, 0.4),
                                                            "q0": (0.0,) * 7}})
    with pytest.raises(ConfigError, match="q0 has 7 values, the robot has 6 joints"):
        get_scenario("sa-jl", bad_q0, robot=robot)
    with pytest.raises(ConfigError, match="unknown scenario 'x'"):
        get_scenario("x", prof, robot=robot)


def test_simulate_refuses_a_scenario_placed_on_another_arm(tools):
    from boundary_learn.errors import ConfigError
    from boundary_learn.simulation import get_scenario, simulate

    prof, robot, _ = tools["ur5"]
    panda_sc = get_scenario("sa-jl", tools["panda"][0], robot=tools["panda"][1])
    with pytest.raises(ConfigError, match="q0 has 7 values, robot ur5 has 6 joints"):
        simulate(panda_sc.with_duration(0.01), robot=robot, profile=prof)


def test_claims_use_the_scenarios_radius_and_floor():
    from boundary_learn.simulation.report import evaluate_claims

    base = {"joint_limit_violations": 0, "min_joint_limit_margin_rad": 0.2}
    on = dict(base, obstacles=[{"centre_m": [0, 0, 0], "radius_m": 0.05}],
              true_min_obstacle_centre_distance_m=0.045)
    off = dict(base, obstacles=on["obstacles"], true_min_obstacle_centre_distance_m=0.0)
    c = evaluate_claims("eca-jl", on, off)
    assert "≥ 5 cm" in c[0].claim and c[0].passed  # 4.5 cm ≥ 5 cm − 1 cm tolerance
    on = dict(base, eps={"singularity": 0.02}, min_manipulability=0.019)
    off = dict(base, eps={"singularity": 0.02}, min_manipulability=0.021)
    c = evaluate_claims("sa-jl", on, off)
    assert c[0].passed and not c[1].passed  # without C4 MI did not fall below 0.02


def test_cli_simulate_ur5_and_an_arm_without_tables(app, tmp_path):
    """`simulate --robot ur5` runs the UR5's table; a profile with no [scenarios.*] (what
    `robot init` writes) runs the default geometry; neither tracebacks."""
    from boundary_learn.robot.profile import RobotProfile

    r = _cli(app, "simulate", "--robot", "ur5", "--scenario", "sa-jl", "--duration", "0.1",
             "--no-plots", "--out", str(tmp_path / "ur5"))
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "ur5" / "metrics.json").read_text())
    assert m["robot"] == "ur5" and m["x_star_m"] == [-0.49, -0.11, 0.43]
    assert np.load(tmp_path / "ur5" / "log.npz")["q"].shape == (11, 6)
    ur5 = RobotProfile.bundled("ur5")
    new = RobotProfile(name="myarm", urdf=str(ur5.urdf_path), srdf=str(ur5.srdf_path),
                       home=ur5.home, end_effector=ur5.end_effector)
    new.save(tmp_path / "myarm.toml")
    r = _cli(app, "simulate", "--profile", str(tmp_path / "myarm.toml"), "--scenario", "sa-jl",
             "--duration", "0.1", "--no-plots", "--out", str(tmp_path / "new"))
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "new" / "metrics.json").read_text())
    assert m["robot"] == "myarm" and m["arm_limits"]["source"].startswith("URDF")
    r = _cli(app, "simulate", "--profile", str(tmp_path / "myarm.toml"), "--scenario", "sca-jl",
             "--duration", "0.1", "--out", str(tmp_path / "new2"))
    _assert_user_error(r, "myarm_sca.npz not found")
    r = _cli(app, "simulate", "--robot", "ur5", "--profile", str(tmp_path / "myarm.toml"),
             "--scenario", "sa-jl", "--out", str(tmp_path / "x"))
    _assert_user_error(r, "give one of --robot")


@needs_models
def test_cli_sca_model_option(app, tmp_path):
    """--sca-model names the file directly (no --model-dir needed)."""
    (tmp_path / "empty").mkdir()
    r = _cli(app, "simulate", "--scenario", "sca-jl", "--duration", "0.05", "--no-plots",
             "--model-dir", str(tmp_path / "empty"), "--sca-model",
             str(MODEL_DIR / "panda_sca.npz"), "--out", str(tmp_path / "o"))
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["model_files"] == {"sca": str(MODEL_DIR / "panda_sca.npz")}
    r = _cli(app, "simulate", "--scenario", "sca-jl", "--sca-model", str(tmp_path / "no.npz"),
             "--out", str(tmp_path / "o2"))
    _assert_user_error(r, "check --sca-model")

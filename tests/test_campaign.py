"""Randomized safety campaign: episode draws (seeded, collision-free starts by exact geometry),
the per-step truth, the CLI (outputs, --json, resume, refusals, user errors) and — slow — a small
campaign against the targets of issue 11."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn_cli.main import app

pytest.importorskip("mujoco")

REPO = Path(__file__).resolve().parents[1]
MODEL_DIR = REPO / "models"
needs_models = pytest.mark.skipif(
    not all((MODEL_DIR / n).is_file() for n in ("panda_sca.npz", "panda_jsdf.npz")),
    reason="no trained Panda models in models/")

JSON_KEYS = ("episodes", "true_self_collision_episodes", "sphere_penetration_episodes",
             "joint_limit_violation_episodes", "velocity_limit_violation_episodes",
             "torque_rate_violation_episodes", "settled_episodes", "fallback_step_fraction",
             "reflex_episodes", "worst")


def _cli(*args: str):
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})


def _assert_user_error(r, needle: str) -> None:
    assert r.exit_code == 2, r.output
    assert needle in r.output, r.output
    assert "Traceback" not in r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.output


@pytest.fixture(scope="module")
def gt(panda):
    from boundary_learn.simulation.ground_truth import GroundTruth

    return GroundTruth(panda)


def _cfg(**kw):
    from boundary_learn.simulation.campaign import CampaignConfig

    return CampaignConfig(**dict({"episodes": 2, "seed": 7, "duration_s": 3.0,
                                  "model_dir": str(MODEL_DIR)}, **kw))


# ------------------------------------------------------------------------------- episode draws
@needs_models
def test_episodes_are_deterministic_in_seed_and_index():
    from boundary_learn.simulation.campaign import make_episode

    a = [make_episode(_cfg(), i) for i in range(4)]
    b = [make_episode(_cfg(), i) for i in (3, 2, 1, 0)][::-1]  # order does not matter
    assert [e.scenario for e in a] == [e.scenario for e in b]
    assert [e.describe() for e in a] == [e.describe() for e in b]
    assert len({e.scenario.q0 for e in a}) == 4  # episodes differ
    other = make_episode(_cfg(seed=8), 0)
    assert other.scenario.q0 != a[0].scenario.q0
    # the episode count does not change episode i
    assert make_episode(_cfg(episodes=50), 2).scenario == a[2].scenario


@needs_models
def test_starts_are_collision_free_by_exact_geometry(panda, gt):
    from boundary_learn.control import PinocchioDynamics, manipulability
    from boundary_learn.simulation.campaign import TARGET_KINDS, make_episode

    cfg = _cfg(duration_s=5.0)
    dyn = PinocchioDynamics.from_robot(panda)
    kinds = set()
    lo, hi = np.asarray(panda.lower), np.asarray(panda.upper)
    for i in range(24):
        e = make_episode(cfg, i)
        s = e.scenario
        q0 = np.asarray(s.q0)
        kinds.add(e.kind)
        assert float(gt.self_distance(q0)[0]) > cfg.start_self_margin_m
        assert np.all(q0 >= lo + cfg.start_joint_margin_rad - 1e-12)
        assert np.all(q0 <= hi - cfg.start_joint_margin_rad + 1e-12)
        assert manipulability(dyn.frame_jacobian(q0)[:3]) > cfg.floor()
        assert cfg.n_spheres[0] <= len(s.obstacles) <= cfg.n_spheres[1]
        if e.kind == "behind_sphere":
            assert s.obstacles
        if s.obstacles:
            assert gt.obstacle_clearance(q0, s.obstacles).min() > cfg.start_sphere_margin_m
        for _, r in s.obstacles:
            assert cfg.sphere_radius_m[0] <= r <= cfg.sphere_radius_m[1]
        assert s.constraints == {"joint_limits", "self_collision", "external_collision",
                                 "singularity", "floor"}
        assert s.forces.pulses
        for p in s.forces.pulses:
            assert cfg.push_force_N[0] - 1e-9 <= np.linalg.norm(p.force) \
                <= cfg.push_force_N[1] + 1e-9
            assert 0 <= p.start < p.end <= cfg.duration_s - cfg.quiet_s
        x0 = dyn.frame_position(q0)
        assert np.linalg.norm(np.asarray(s.x_star) - x0) >= cfg.min_target_distance_m
    assert kinds == set(TARGET_KINDS)


def test_campaign_geometry_comes_from_the_profile():
    """Panda: the numbers the campaign used before the profiles (shoulder z = 0.333 m, targets
    0.3–0.75 m from it, inside-body box |x|, |y| ≤ 0.12 m, z ≤ 0.55 m, ε_SA 0.05); UR5: its own
    [campaign] table."""
    from boundary_learn.simulation.campaign import CampaignConfig, CampaignGeometry

    for arm, shoulder, column, top, floor in (("panda", (0.0, 0.0, 0.333), 0.12, 0.55, 0.05),
                                              ("ur5", (0.0, 0.13585, 0.089159), 0.10, 0.3,
                                               0.02)):
        cfg = CampaignConfig(episodes=1, robot=arm)
        prof = cfg.robot_profile()
        g = CampaignGeometry.of(prof, prof.robot())
        assert g.shoulder == pytest.approx(shoulder, abs=1e-12)
        assert g.target_distance_m == (0.3, 0.75) and g.min_target_z_m == 0.1
        assert (g.base_column_radius_m, g.base_column_top_m) == (column, top)
        assert cfg.floor() == floor
        assert cfg.model_paths()["sca"].name == f"{arm}_sca.npz"
    assert CampaignConfig(episodes=1, robot="ur5", sa_floor=0.03).floor() == 0.03


def test_ur5_episodes_are_drawn_on_the_ur5(ur5):
    """Campaign episodes on the UR5 (start in the exact free space; no models needed without
    start_in_safe_set): 6-D starts, targets where the profile puts them."""
    from boundary_learn.simulation.campaign import CampaignConfig, make_episode
    from boundary_learn.simulation.ground_truth import GroundTruth

    cfg = CampaignConfig(episodes=6, robot="ur5", start_in_safe_set=False, duration_s=5.0)
    gt = GroundTruth(ur5)
    shoulder = np.array([0.0, 0.13585, 0.089159])
    for i in range(6):
        e = make_episode(cfg, i)
        s = e.scenario
        assert len(s.q0) == 6 and s.robot == "ur5" and s.sa_floor == 0.02
        assert float(gt.self_distance(np.asarray(s.q0))[0]) > cfg.start_self_margin_m
        x = np.asarray(s.x_star)
        if e.kind == "inside_body":
            assert np.all(np.abs(x[:2]) <= 0.10) and 0.1 <= x[2] <= 0.3
        elif e.kind == "workspace":
            assert 0.3 <= np.linalg.norm(x - shoulder) <= 0.75 and x[2] >= 0.1


def test_aggregate_counts_flags_and_names_the_worst_episode():
    from boundary_learn.simulation.campaign import AGGREGATE_KEYS, aggregate

    flags = dict.fromkeys(("true_self_collision", "sphere_penetration", "joint_limit_violation",
                           "velocity_limit_violation", "acceleration_limit_violation",
                           "torque_limit_violation", "torque_rate_violation", "reflex",
                           "settled", "fallback"), False)

    def ep(i, sd, speed, fb, **f):
        return {"index": i, "steps": 1000, "qp_fallback_steps": fb,
                "true_min_self_distance_m": sd, "max_joint_speed_ratio": speed,
                "true_min_obstacle_clearance_m": None, "flags": dict(flags, **f),
                "reflex_steps_by_kind": {"velocity": int(speed > 1)}}

    a = aggregate([ep(0, 0.05, 0.5, 0, settled=True), ep(1, -0.01, 1.5, 3,
                   true_self_collision=True, velocity_limit_violation=True, reflex=True),
                   ep(2, 0.02, 0.9, 1, settled=True)])
    assert set(AGGREGATE_KEYS) <= set(a)
    assert a["episodes"] == 3 and a["true_self_collision_episodes"] == 1
    assert a["velocity_limit_violation_episodes"] == 1 and a["settled_episodes"] == 2
    assert a["sphere_penetration_episodes"] == 0 and a["reflex_episodes"] == 1
    assert a["fallback_step_fraction"] == pytest.approx(4 / 3000)
    assert a["worst"]["min_self_distance_m"] == {"value": -0.01, "episode": 1}
    assert a["worst"]["max_joint_speed_ratio"] == {"value": 1.5, "episode": 1}
    assert a["worst"]["min_sphere_clearance_m"] is None
    assert a["reflex_episodes_by_kind"] == {"velocity": 1}


# ------------------------------------------------------------------------------------------ CLI
@needs_models
def test_cli_two_episodes_json_and_resume(tmp_path):
    out = tmp_path / "camp"
    args = ("campaign", "--episodes", "2", "--seed", "3", "--duration", "3",
            "--model-dir", str(MODEL_DIR), "--out", str(out))
    r = _cli(*args, "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)
    for k in JSON_KEYS:
        assert k in s, k
    assert s["episodes"] == 2 and s["ran_episodes"] == 2
    assert s["steps"] == 2 * 3000
    c = json.loads((out / "campaign.json").read_text())
    assert c["status"] == "finished" and c["seed"] == 3 and len(c["episodes"]) == 2
    assert c["aggregate"]["episodes"] == 2
    for i in range(2):
        d = out / f"episode-{i:04d}"
        m = json.loads((d / "metrics.json").read_text())
        assert m["episode"]["index"] == i and m["steps"] == 3000
        assert m["truth_source"]
        with np.load(d / "log.npz", allow_pickle=False) as log:
            assert {"t", "q", "dq", "tau", "x", "self_distance"} <= set(log.files)
            assert log["q"].shape == (len(log["t"]), 7)
            assert log["t"][-1] == pytest.approx(3.0)
        # the summary in campaign.json is the episode's own metrics
        assert c["episodes"][i]["max_joint_speed_ratio"] == m["max_joint_speed_ratio"]
        assert c["episodes"][i]["flags"] == m["flags"]
    stamp = (out / "episode-0001" / "metrics.json").stat().st_mtime_ns
    # resume: nothing to run, same totals; the human-readable form prints the table
    r2 = _cli(*args)
    assert r2.exit_code == 0, r2.output
    assert "2 episodes (0 run now" in r2.output and "self-collision episodes" in r2.output
    assert (out / "episode-0001" / "metrics.json").stat().st_mtime_ns == stamp
    # a third episode: only it runs
    r3 = _cli(*args[:2], "3", *args[3:], "--json")
    assert r3.exit_code == 0, r3.output
    s3 = json.loads(r3.output)
    assert s3["episodes"] == 3 and s3["ran_episodes"] == 1
    assert (out / "episode-0001" / "metrics.json").stat().st_mtime_ns == stamp
    # another config in the same folder: refused, nothing touched; --force starts over
    r4 = _cli(*args[:4], "4", *args[5:], "--json")
    _assert_user_error(r4, "another configuration")
    assert "differs in: seed" in r4.output
    assert (out / "episode-0002").is_dir()
    r5 = _cli("campaign", "--episodes", "1", "--seed", "4", "--duration", "3",
              "--model-dir", str(MODEL_DIR), "--out", str(out), "--json", "--force")
    assert r5.exit_code == 0, r5.output
    assert not (out / "episode-0001").exists()
    assert json.loads((out / "campaign.json").read_text())["seed"] == 4


@needs_models
def test_cli_rerun_of_an_episode_reproduces_it(tmp_path):
    """An episode is rerunnable from (seed, index) alone: run_episode in this process gives
    the trajectory the campaign's worker processes computed."""
    from boundary_learn.simulation.campaign import run_episode

    out = tmp_path / "camp"
    r = _cli("campaign", "--episodes", "2", "--seed", "11", "--duration", "3", "--workers", "2",
             "--model-dir", str(MODEL_DIR), "--out", str(out), "--json")
    assert r.exit_code == 0, r.output
    assert json.loads((out / "campaign.json").read_text())["workers_used"] == min(
        2, len(os.sched_getaffinity(0)))
    m = run_episode(_cfg(seed=11), 1, tmp_path / "again")
    with np.load(out / "episode-0001" / "log.npz") as a, \
            np.load(tmp_path / "again" / "episode-0001" / "log.npz") as b:
        np.testing.assert_array_equal(a["q"], b["q"])
    assert m["episode"] == json.loads((out / "episode-0001" / "metrics.json").read_text()
                                      )["episode"]


@needs_models
@pytest.mark.skipif(not (MODEL_DIR / "panda_sca_wide.npz").is_file(), reason="no wide SCA")
def test_cli_sca_model_override_is_used_and_recorded(tmp_path):
    import hashlib

    wide = MODEL_DIR / "panda_sca_wide.npz"
    out = tmp_path / "camp"
    r = _cli("campaign", "--episodes", "1", "--duration", "3", "--sca-model", str(wide),
             "--model-dir", str(MODEL_DIR), "--out", str(out), "--json")
    assert r.exit_code == 0, r.output
    sha = hashlib.sha256(wide.read_bytes()).hexdigest()
    c = json.loads((out / "campaign.json").read_text())
    assert c["fingerprint"]["model_sha256"]["sca"] == sha
    assert c["models"]["sca"] == str(wide)
    assert hashlib.sha256((out / "models" / "panda_sca.npz").read_bytes()).hexdigest() == sha
    m = json.loads((out / "episode-0000" / "metrics.json").read_text())
    assert m["model_files"] == {"sca": str(out / "models" / "panda_sca.npz"),
                                "jsdf": str(out / "models" / "panda_jsdf.npz")}
    # the same command with the default SCA model is another campaign
    r2 = _cli("campaign", "--episodes", "1", "--duration", "3", "--model-dir", str(MODEL_DIR),
              "--out", str(out), "--json")
    _assert_user_error(r2, "differs in: model_sha256")


@needs_models
def test_cli_user_errors_are_one_line_exit_2(tmp_path, panda, ur5):
    from boundary_learn.export.modelfile import read_model_file, write_model_file

    base = ("campaign", "--seed", "0", "--duration", "3")
    _assert_user_error(_cli(*base, "--episodes", "0", "--out", str(tmp_path / "a")),
                       "--episodes must be >= 1")
    _assert_user_error(_cli(*base, "--episodes", "-3", "--out", str(tmp_path / "a")),
                       "--episodes must be >= 1")
    _assert_user_error(_cli(*base[:3], "--duration", "0", "--episodes", "1",
                            "--out", str(tmp_path / "a")), "--duration must be > 0")
    _assert_user_error(_cli(*base[:3], "--duration", "2", "--episodes", "1",
                            "--out", str(tmp_path / "a")), "--duration must be >= 2.8 s")
    _assert_user_error(_cli(*base, "--episodes", "1", "--workers", "0",
                            "--out", str(tmp_path / "a")), "--workers must be >= 1")
    _assert_user_error(_cli(*base, "--episodes", "1", "--model-dir", str(tmp_path / "none"),
                            "--out", str(tmp_path / "a")), "not found")
    _assert_user_error(_cli(*base, "--episodes", "1", "--sca-model", str(tmp_path / "x.npz"),
                            "--model-dir", str(MODEL_DIR), "--out", str(tmp_path / "a")),
                       "x.npz not found")
    assert not (tmp_path / "a").exists()  # nothing written on a user error
    meta, arrays = read_model_file(MODEL_DIR / "panda_sca.npz")
    for robot_id, needle in (
        (dict(panda.identity(), name="fr3", urdf_sha256="0" * 64), "trained for robot 'fr3'"),
        (ur5.identity(), "error:"),
    ):
        p = tmp_path / f"{robot_id['name']}_sca.npz"
        write_model_file(p, arrays, dict(meta, robot=robot_id))
        _assert_user_error(_cli(*base, "--episodes", "1", "--sca-model", str(p),
                                "--model-dir", str(MODEL_DIR), "--out", str(tmp_path / "b")),
                           needle)
    # a folder that is not a campaign is never overwritten, not even with --force
    other = tmp_path / "other"
    other.mkdir()
    (other / "precious.txt").write_text("keep")
    for extra in ((), ("--force",)):
        _assert_user_error(_cli(*base, "--episodes", "1", "--model-dir", str(MODEL_DIR),
                                "--out", str(other), *extra), "not a campaign")
    assert (other / "precious.txt").read_text() == "keep"


# ------------------------------------------------------------------------------------ report
@needs_models
def test_report_section_runs_a_campaign_and_plots_it(tmp_path):
    from boundary_learn.simulation.campaign_report import campaign_section

    md = campaign_section(tmp_path / "campaign", 1, model_dir=MODEL_DIR, quick=True, seed=2)
    assert md.startswith("## Randomized safety campaign")
    assert "| episodes with a true self-collision |" in md and "/1 |" in md
    assert "![campaign histograms](campaign/campaign_histograms.png)" in md
    assert (tmp_path / "campaign" / "campaign_histograms.png").stat().st_size > 1000
    c = json.loads((tmp_path / "campaign" / "campaign.json").read_text())
    assert c["config"]["duration_s"] == 3.0 and c["aggregate"]["episodes"] == 1


def test_report_section_marks_missed_targets(tmp_path):
    from boundary_learn.simulation.campaign import CampaignConfig, aggregate
    from boundary_learn.simulation.campaign_report import campaign_markdown

    flags = dict.fromkeys(("true_self_collision", "sphere_penetration", "joint_limit_violation",
                           "velocity_limit_violation", "acceleration_limit_violation",
                           "torque_limit_violation", "torque_rate_violation", "reflex",
                           "settled", "fallback"), False)
    eps = [{"index": i, "steps": 1000, "qp_fallback_steps": 0, "true_min_self_distance_m": 0.1,
            "true_min_obstacle_clearance_m": 0.05, "max_joint_speed_ratio": 0.5,
            "max_torque_rate_Nm_s": 500.0, "flags": dict(flags, settled=i < 18,
                                                          sphere_penetration=i == 3)}
           for i in range(20)]
    camp = {"aggregate": aggregate(eps), "episodes": eps, "seed": 0,
            "config": CampaignConfig(episodes=20).to_dict()}
    md = campaign_markdown(camp, tmp_path)
    rows = {ln.split("|")[1].strip(): ln for ln in md.splitlines() if ln.startswith("| ")}
    assert rows["episodes with a sphere penetration"].endswith("| **fail** |")
    assert "18/20" in rows["episodes settled (‖q̇‖ < 0.05 rad/s over the last second)"]
    assert rows["episodes settled (‖q̇‖ < 0.05 rad/s over the last second)"].endswith(
        "| **fail** |")  # 90 % < 95 %
    assert rows["episodes with a true self-collision"].endswith("| pass |")


def test_compare_markdown_puts_campaigns_side_by_side():
    from boundary_learn.simulation.campaign import CampaignConfig, aggregate
    from boundary_learn.simulation.campaign_report import compare_markdown

    flags = dict.fromkeys(("true_self_collision", "sphere_penetration", "joint_limit_violation",
                           "velocity_limit_violation", "acceleration_limit_violation",
                           "torque_limit_violation", "torque_rate_violation", "reflex",
                           "settled", "fallback"), False)

    def camp(speed, vel_flag):
        eps = [{"index": i, "steps": 1000, "qp_fallback_steps": i, "max_joint_speed_ratio": sp,
                "flags": dict(flags, velocity_limit_violation=vel_flag(sp))}
               for i, sp in enumerate(speed)]
        return {"aggregate": aggregate(eps), "episodes": eps, "seed": 0,
                "config": CampaignConfig(episodes=len(eps)).to_dict()}

    md = compare_markdown({"before": camp([3.0, 5.0, 4.0], lambda v: v > 1),
                           "after": camp([0.5, 0.9, 0.7], lambda v: v > 1)})
    lines = md.splitlines()
    assert lines[0] == "| | before | after |"
    row = next(ln for ln in lines if ln.startswith("| episodes with a joint-velocity"))
    assert row.endswith("| 3/3 | 0/3 |")
    row = next(ln for ln in lines if ln.startswith("| max joint-speed ratio"))
    assert "| 4 / 5 (ep. 1) | 0.7 / 0.9 (ep. 1) |" in row
    row = next(ln for ln in lines if ln.startswith("| QP fallback steps"))
    assert row.endswith("| 0.100 % | 0.100 % |")


def test_report_cli_rejects_negative_campaign_episodes(tmp_path):
    _assert_user_error(_cli("report", "--quick", "--campaign-episodes", "-1",
                            "--out", str(tmp_path / "r")), "--campaign-episodes must be >= 0")


# ----------------------------------------------------------------------------- slow: targets
@pytest.mark.slow
@needs_models
def test_small_campaign_meets_the_targets(tmp_path):
    """Issue 11's targets on a fresh seed: 10 episodes of the default duration, all
    constraints, pushes."""
    from boundary_learn.simulation.campaign import CampaignConfig, run_campaign

    cfg = _cfg(episodes=10, seed=20261215, duration_s=CampaignConfig(episodes=1).duration_s)
    a = run_campaign(cfg, tmp_path / "camp")["aggregate"]
    assert a["episodes"] == 10
    assert a["true_self_collision_episodes"] == 0, a["worst"]
    assert a["sphere_penetration_episodes"] == 0, a["worst"]
    assert a["joint_limit_violation_episodes"] == 0, a["worst"]
    assert a["velocity_limit_violation_episodes"] == 0, a["worst"]
    assert a["torque_rate_violation_episodes"] == 0, a["worst"]
    assert a["fallback_step_fraction"] <= 1e-3, a
    assert a["settled_episodes"] >= 0.95 * a["episodes"], a


def test_an_arm_given_by_its_urdf_alone_gets_its_campaign_table_measured():
    """--urdf alone: the [campaign] and [workspace] tables are measured on the arm (the Panda's
    defaults — MI floor 0.05 m³, floor at z = 0 — admit no start pose of the TALOS left arm)."""
    from boundary_learn.robot.assets import example_robot_data_root
    from boundary_learn.simulation.campaign import CampaignConfig

    urdf = example_robot_data_root() / "robots/talos_data/robots/talos_left_arm.urdf"
    if not urdf.is_file():
        pytest.skip("no TALOS arm in example-robot-data")
    cfg = CampaignConfig(episodes=1, urdf=str(urdf))
    prof = cfg.robot_profile()
    assert {"sa_floor", "reach_m", "start_self_margin_m"} <= set(prof.campaign)
    assert cfg.floor() == prof.campaign["sa_floor"] < 0.05
    assert prof.floor_z() < 0.0  # its home hangs below the base frame
    assert cfg.robot_profile() is prof  # measured once per process


@needs_models
def test_a_start_without_a_target_gets_a_new_start():
    """Seed 4, episode 1 (behind_sphere): its first start pose admits no sphere in the way
    within 200 draws; the episode draws a new start instead of failing as an internal error
    (episodes whose first start works are drawn exactly as before)."""
    from boundary_learn.simulation.campaign import make_episode

    e = make_episode(_cfg(seed=4), 1)
    assert e.kind == "behind_sphere" and len(e.scenario.obstacles) >= 1
    assert e.start_draws >= 2
    assert e.start_min_sphere_clearance_m is not None and e.start_min_sphere_clearance_m > 0

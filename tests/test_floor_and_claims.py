"""Issue 20, items 4–6: the workspace floor (and table) constraint under every link, honest
"zero violations" claims that count every hard row, settling split into reached-target and
constrained-equilibrium, target feasibility in the campaign, and ``bench controller``'s tail
(p99, max) with the campaign's models."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

REPO = Path(__file__).resolve().parents[1]
MODEL_DIR = REPO / "models"
needs_models = pytest.mark.skipif(
    not all((MODEL_DIR / n).is_file() for n in ("panda_sca.npz", "panda_jsdf.npz")),
    reason="no trained Panda models in models/")

#: A table box in front of the Panda (m): the arm's home pose is clear of it.
TABLE = ((0.35, -0.4, -0.1), (0.9, 0.4, 0.2))


def _with_table(profile: Any) -> Any:
    return dataclasses.replace(profile, workspace={
        "floor_z": 0.0, "table_min": list(TABLE[0]), "table_max": list(TABLE[1])})


# ------------------------------------------------------------------------------ the profile
def test_workspace_table_of_a_profile(tmp_path: Path) -> None:
    from boundary_learn.errors import ConfigError
    from boundary_learn.robot.profile import RobotProfile

    prof = RobotProfile.bundled("panda")
    assert prof.floor_z() == 0.0 and prof.table_box() is None
    body = (REPO / "boundary_learn/robot/profiles/panda.toml").read_text()  # erd: paths only
    p = tmp_path / "arm.toml"
    p.write_text(body + "\n[workspace]\nfloor_z = -0.02\ntable_min = [0.3, -0.4, -0.1]\n"
                 "table_max = [0.9, 0.4, 0.2]\n")
    got = RobotProfile.load(p)
    assert got.floor_z() == -0.02
    assert got.table_box() == ((0.3, -0.4, -0.1), (0.9, 0.4, 0.2))
    assert got.sha256() != prof.sha256()
    again = RobotProfile.load(got.save(tmp_path / "again.toml"))  # written and read back
    assert again.table_box() == got.table_box() and again.floor_z() == -0.02
    for bad, msg in (("[workspace]\nfloor = 1\n", "unknown key"),
                     ("[workspace]\ntable_min = [0, 0, 0]\n", "both table_min and table_max"),
                     ("[workspace]\ntable_min = [0, 0, 0]\ntable_max = [1, 1, 0]\n",
                      "must be below")):
        p.write_text(body + "\n" + bad)
        with pytest.raises(ConfigError, match=msg):
            RobotProfile.load(p)


# --------------------------------------------------------------------------- the constraint
@pytest.mark.parametrize("table", [None, TABLE])
def test_floor_rows_match_finite_differences(a: Any, rng: np.random.Generator,
                                             table: Any) -> None:
    """h, ḣ = ∇h·q̇ and ḧ = ∇h·q̈ + q̇ᵀ∇²h q̇ of every row against finite differences along
    q(t) = q + q̇t + ½q̈t² (floor and table rows)."""
    from boundary_learn.control import FloorBarrier

    b = FloorBarrier(a.robot, table=table)
    assert b.n_rows == (len(b._floor_bodies) + (len(b.bodies) if table else 0)) * 2
    assert not b.soft and b.relative_degree == 2
    dyn = a.dyn
    for _ in range(3):
        q = a.home + rng.uniform(-0.5, 0.5, a.n)
        dq, ddq = rng.uniform(-1, 1, a.n), rng.uniform(-2, 2, a.n)
        bv = b.evaluate(dyn.compute(q, dq))

        def h(t: float, q: np.ndarray = q, dq: np.ndarray = dq,
              ddq: np.ndarray = ddq) -> np.ndarray:
            return b.evaluate(dyn.compute(q + dq * t + 0.5 * ddq * t * t, dq + ddq * t)).h

        e = 1e-4
        hp, h0, hm = h(e), h(0.0), h(-e)
        same = np.abs(hp - hm) < 1e-2  # rows whose vertex did not switch within ±e
        assert same.mean() > 0.8
        np.testing.assert_allclose(h0, bv.h)
        np.testing.assert_allclose(((hp - hm) / (2 * e))[same], (bv.grad @ dq)[same],
                                   atol=1e-6)
        np.testing.assert_allclose(((hp - 2 * h0 + hm) / e**2)[same],
                                   (bv.grad @ ddq + bv.curvature)[same], atol=1e-4)


def test_floor_rows_see_the_exact_lowest_point_of_the_meshes(a: Any) -> None:
    """Each body's lowest row is its collision meshes' lowest point: equal (to round-off) to the
    exact-geometry truth, which uses the raw mesh vertices and the URDF tree's FK (not the
    constraint's hull vertices, nor Pinocchio). Bodies that cannot be lowered have no rows."""
    from boundary_learn.control import FloorBarrier
    from boundary_learn.simulation.ground_truth import GroundTruth

    gt = GroundTruth(a.robot)
    b = FloorBarrier(a.robot, margin=0.0)
    # the first body (Panda link1, UR5 shoulder) turns about the vertical: no floor rows
    assert 0 not in b._floor_bodies and len(b._floor_bodies) == len(b.bodies) - 1
    Q = a.robot.sample_uniform(np.random.default_rng(3), 50)
    truth = gt.floor_clearance(Q)
    for q, t in zip(Q, truth, strict=True):
        lowest = b.evaluate(a.dyn.compute(q, np.zeros(a.n))).h.reshape(-1, 2)[:, 0]
        for row, body in zip(lowest, b._floor_bodies, strict=True):
            want = min(t[gt.floor_links.index(ln)] for ln in b.bodies[body].links)
            assert row == pytest.approx(want, abs=1e-9)


def _closed_loop(profile: Any, robot: Any, x_star: Any, constraints: tuple[str, ...],
                 steps: int = 2500) -> tuple[np.ndarray, list[int]]:
    """Run the controller on the MuJoCo plant from home towards x* (DS capped at 0.5 m/s);
    return q at every step and the fallback levels."""
    from boundary_learn.control import ControllerConfig, controller_for
    from boundary_learn.simulation.ds import SaturatedLinearDS
    from boundary_learn.simulation.plant import make_plant

    dyn, qp = controller_for(profile, SaturatedLinearDS(list(x_star), 50.0, 0.5), robot=robot,
                             constraints=constraints,
                             config=ControllerConfig(damping=(20.0,) * 3, eps_sa=0.02))
    sim = make_plant("mujoco", robot, (), dt=1e-3)
    sim.reset(profile.home_q(robot))
    Q, levels = [], []
    for _ in range(steps):
        s = dyn.compute(sim.q, sim.dq)
        tau, diag = qp.step(s)
        Q.append(s.q.copy())
        levels.append(diag.fallback_level)
        sim.step(tau, np.zeros(3))
    return np.array(Q), levels


@pytest.mark.parametrize("name,x_star", [("panda", (0.55, 0.1, -0.3)),
                                         ("ur5", (0.1, 0.55, -0.3))])
def test_floor_holds_in_closed_loop(name: str, x_star: tuple[float, ...]) -> None:
    """The DS pulls the end effector 30 cm below the mounting plane (MuJoCo plant, 2.5 s):
    with the floor no link's mesh goes below it (exact geometry; held at the 1-cm margin),
    without it the arm goes through."""
    from boundary_learn.robot.profile import RobotProfile
    from boundary_learn.simulation.ground_truth import GroundTruth

    prof = RobotProfile.bundled(name)
    robot = prof.robot()
    gt = GroundTruth(robot)
    base = ("joint_limits", "joint_velocity", "singularity", "torque_rate")
    Q, levels = _closed_loop(prof, robot, x_star, (*base[:2], "floor", *base[2:]))
    clearance = gt.floor_clearance(Q, prof.floor_z()).min(axis=1)
    assert max(levels) == 0
    assert clearance.min() >= 0.01 - 1e-3  # the margin ε, up to the discrete step
    assert clearance[-200:].max() < 0.02  # pressed down onto it: the test can fail
    Q_off, _ = _closed_loop(prof, robot, x_star, base)
    assert gt.floor_clearance(Q_off, prof.floor_z()).min() < -0.1


def test_table_box_holds_in_closed_loop() -> None:
    """A table box from the profile's [workspace]: the DS pulls the end effector into it; the
    links' convex pieces stay outside (exact signed distance, GJK/EPA)."""
    from boundary_learn.robot.profile import RobotProfile
    from boundary_learn.simulation.ground_truth import GroundTruth

    prof = _with_table(RobotProfile.bundled("panda"))
    robot = prof.robot()
    Q, levels = _closed_loop(prof, robot, (0.6, 0.1, 0.0), (
        "joint_limits", "joint_velocity", "floor", "singularity", "torque_rate"), steps=2000)
    clr = GroundTruth(robot).table_clearance(Q[::20], TABLE).min(axis=1)
    assert max(levels) == 0
    assert clr.min() >= 0.01 - 1e-3 and clr[-10:].max() < 0.02


def test_simulate_with_the_floor_measures_it() -> None:
    """A scenario naming ``floor``: the controller has the rows, the metrics the truth."""
    from boundary_learn.simulation.runner import HARD_ROWS, simulate
    from boundary_learn.simulation.scenarios import get_scenario

    sc = dataclasses.replace(get_scenario("sa-jl", "panda").with_duration(0.2),
                             constraints=frozenset({"joint_limits", "singularity", "floor"}))
    m = simulate(sc, plant="pinocchio").metrics
    assert "floor" in m["min_h"] and m["min_h"]["floor"] > 0
    assert m["floor_z_m"] == 0.0 and m["true_floor_penetration_steps"] == 0
    assert m["true_min_floor_clearance_m"] == pytest.approx(
        min(m["true_min_floor_clearance_per_link_m"].values()))
    assert set(m["hard_violation_steps"]) == set(HARD_ROWS)
    assert m["hard_violation_free"] is True and m["table_box_m"] is None
    for k in ("reached_target", "constrained_equilibrium", "settle_time_s", "reach_time_s"):
        assert k in m


# ---------------------------------------------------------------------------- honest claims
def _clean_metrics() -> dict[str, Any]:
    """Metrics of a run with every hard row clean (a 'perturb' / 'all' run's keys)."""
    return {
        "true_min_self_distance_m": 0.05, "true_self_collision_steps": 0,
        "joint_limit_violations": 0, "min_joint_limit_margin_rad": 0.2,
        "final_position_error_m": 0.001, "min_manipulability": 0.2,
        "eps": {"singularity": 0.1}, "passivity_min_balance_J": 0.0, "passive_fraction": 0.5,
        "obstacles": [{"centre_m": [0, 0, 0], "radius_m": 0.1}],
        "true_min_obstacle_centre_distance_m": 0.12, "true_min_obstacle_clearance_m": 0.02,
        "true_sphere_penetration_steps": 0,
        "max_joint_speed_ratio": 0.95, "max_torque_ratio": 0.8, "max_torque_rate_ratio": 0.98,
        "max_joint_acceleration_ratio": 3.0,  # acceleration is a soft row: not counted
        "reflex_steps": 4,
        "reflex_steps_by_kind": {"position": 0, "velocity": 0, "acceleration": 4, "torque": 0,
                                 "torque_rate": 0},
        "true_min_floor_clearance_m": 0.1, "true_floor_penetration_steps": 0,
    }


INJECTED = {
    "velocity (steps)": {"reflex_steps_by_kind": {"velocity": 3}},
    "velocity (peak only)": {"max_joint_speed_ratio": 1.2},
    "torque rate (steps)": {"reflex_steps_by_kind": {"torque_rate": 1}},
    "torque rate (peak only)": {"max_torque_rate_ratio": 1.96},
    "torque": {"reflex_steps_by_kind": {"torque": 2}, "max_torque_ratio": 1.01},
    "floor": {"true_floor_penetration_steps": 7, "true_min_floor_clearance_m": -0.21},
    "joint position": {"reflex_steps_by_kind": {"position": 1}},
}


@pytest.mark.parametrize("what", list(INJECTED))
def test_zero_violation_claims_count_every_hard_row(what: str) -> None:
    from boundary_learn.simulation.report import evaluate_claims
    from boundary_learn.simulation.runner import hard_violation_steps

    on = _clean_metrics()
    off = dict(on, true_min_obstacle_centre_distance_m=0.05)
    assert all(v == 0 for v in hard_violation_steps(on).values())
    keys = {"perturb": "zero hard-constraint violations", "all": "all constraints satisfied"}
    for name, key in keys.items():
        assert next(c for c in evaluate_claims(name, on, off) if key in c.claim).passed, name
    bad = dict(on)
    for k, v in INJECTED[what].items():
        bad[k] = dict(on[k], **v) if isinstance(v, dict) else v
    counted = hard_violation_steps(bad)
    assert sum(v or 0 for v in counted.values()) >= 1, counted
    for name, key in keys.items():
        c = next(c for c in evaluate_claims(name, bad, off) if key in c.claim)
        assert not c.passed, (name, what)
        assert "violations:" in c.ours


def test_claims_name_the_rows_they_could_not_count() -> None:
    """Metrics written before a check existed: the claim says what it did not measure."""
    from boundary_learn.simulation.report import hard_rows_text

    old = {k: v for k, v in _clean_metrics().items()
           if k not in ("true_min_floor_clearance_m", "true_floor_penetration_steps")}
    assert "not measured: floor" in hard_rows_text(old)
    assert "not measured" not in hard_rows_text(_clean_metrics())


def test_campaign_flags_count_the_floor_and_every_hard_row() -> None:
    from boundary_learn.simulation.campaign import _flags

    m = dict(_clean_metrics(), qp_fallback_steps=0, settled=True, reached_target=False,
             constrained_equilibrium=True, target={"feasible": False})
    f = _flags(m)
    assert not f["hard_violation"] and not f["floor_penetration"]
    assert f["settled"] and f["constrained_equilibrium"] and not f["reached_target"]
    assert f["target_feasible"] is False
    f = _flags(dict(m, true_floor_penetration_steps=3, true_min_floor_clearance_m=-0.05))
    assert f["floor_penetration"] and f["hard_violation"]
    f = _flags(dict(m, reflex_steps_by_kind={"velocity": 2}, max_joint_speed_ratio=1.1))
    assert f["hard_violation"] and f["velocity_limit_violation"]


def test_aggregate_splits_settled_and_counts_feasible_targets(tmp_path: Path) -> None:
    from boundary_learn.simulation.campaign import AGGREGATE_KEYS, aggregate
    from boundary_learn.simulation.campaign_report import campaign_markdown

    base = dict.fromkeys(("true_self_collision", "sphere_penetration", "joint_limit_violation",
                          "velocity_limit_violation", "acceleration_limit_violation",
                          "torque_limit_violation", "torque_rate_violation", "reflex",
                          "settled", "fallback", "floor_penetration", "hard_violation",
                          "reached_target", "constrained_equilibrium"), False)
    kinds = [(True, True, False), (True, True, False), (True, False, False),  # feasible
             (False, False, True), (False, False, True), (None, False, True)]
    eps = [{"index": i, "steps": 1000, "qp_fallback_steps": 0,
            "true_min_floor_clearance_m": 0.05 - 0.1 * (i == 2),
            "flags": dict(base, settled=reached or eq, reached_target=reached,
                          constrained_equilibrium=eq, target_feasible=feas,
                          floor_penetration=i == 2, hard_violation=i == 2)}
           for i, (feas, reached, eq) in enumerate(kinds)]
    a = aggregate(eps)
    assert set(AGGREGATE_KEYS) <= set(a)
    assert a["settled_episodes"] == 5 and a["reached_target_episodes"] == 2
    assert a["constrained_equilibrium_episodes"] == 3
    assert (a["feasible_target_episodes"], a["infeasible_target_episodes"]) == (3, 2)
    assert a["reached_feasible_target_episodes"] == 2
    assert a["reached_feasible_target_fraction"] == pytest.approx(2 / 3)
    assert a["equilibrium_infeasible_target_fraction"] == 1.0
    assert a["floor_penetration_episodes"] == 1 and a["hard_violation_episodes"] == 1
    assert a["worst"]["min_floor_clearance_m"]["episode"] == 2
    from boundary_learn.simulation.campaign import CampaignConfig

    md = campaign_markdown({"aggregate": a, "episodes": eps, "seed": 0,
                            "config": CampaignConfig(episodes=6).to_dict()}, tmp_path)
    rows = {ln.split("|")[1].strip(): ln for ln in md.splitlines() if ln.startswith("| ")}
    floor_row = rows["episodes with a link below the floor (exact meshes)"]
    assert "1/6" in floor_row and floor_row.endswith("| **fail** |")
    reach = next(v for k, v in rows.items() if k.startswith("episodes with a feasible target"))
    assert "2/3" in reach and reach.endswith("| **fail** |")
    eq = next(v for k, v in rows.items() if k.startswith("episodes with an infeasible target"))
    assert "2/2" in eq and eq.endswith("| pass |")


def test_settling_splits_reached_target_and_constrained_equilibrium() -> None:
    from boundary_learn.simulation.runner import settling

    n = 3001  # 3 s at 1 kHz
    dq = np.zeros((n, 7))
    dq[:1200] = 0.3  # moving for 1.2 s, then at rest
    far = np.full(n, 0.2)
    near = np.where(np.arange(n) < 1500, 0.2, 0.01)
    s = settling(dq, near, 1e-3)
    assert s["settled"] and s["reached_target"] and not s["constrained_equilibrium"]
    assert s["settle_time_s"] == pytest.approx(1.2) and s["reach_time_s"] == pytest.approx(1.5)
    s = settling(dq, far, 1e-3)
    assert s["settled"] and s["constrained_equilibrium"] and not s["reached_target"]
    assert s["reach_time_s"] is None
    dq[-500:] = 0.3  # moving again in the last second
    s = settling(dq, near, 1e-3)
    assert not (s["settled"] or s["reached_target"] or s["constrained_equilibrium"])
    assert s["settle_time_s"] is None


@needs_models
def test_campaign_starts_above_the_floor_and_marks_infeasible_targets() -> None:
    """Start poses keep every moving link above the floor (exact meshes); an ``inside_body``
    target has no admissible rest, a ``workspace`` target (usually) has one; the floor
    constraint is named by default and the draws do not depend on it."""
    from boundary_learn.simulation.campaign import (
        CampaignConfig,
        _tools,
        make_episode,
        target_feasibility,
    )

    cfg = CampaignConfig(episodes=12, seed=7, duration_s=3.0, model_dir=str(MODEL_DIR))
    tools = _tools(cfg, cfg.model_paths()["sca"])
    seen: dict[str, list[Any]] = {}
    for i in range(9):
        e = make_episode(cfg, i)
        q0 = np.asarray(e.scenario.q0)
        assert tools.gt.floor_clearance(q0).min() >= cfg.start_floor_margin_m
        assert "floor" in e.scenario.constraints
        off = make_episode(dataclasses.replace(cfg, floor_constraint=False), i)
        assert off.scenario.q0 == e.scenario.q0 and "floor" not in off.scenario.constraints
        seen.setdefault(e.kind, []).append(target_feasibility(cfg, tools, e)["feasible"])
    assert seen["inside_body"] and not any(seen["inside_body"])
    assert any(seen["workspace"])
    assert target_feasibility(dataclasses.replace(cfg, feasibility_seeds=0), tools,
                              make_episode(cfg, 0))["feasible"] is None


# ------------------------------------------------------------------------------- the bench
def test_bench_reports_p99_and_max_with_the_campaigns_models() -> None:
    from boundary_learn.bench.controller import run
    from boundary_learn_cli.main import app

    res = run(iterations=40, warmup=5, cvxpy_iterations=3, cvxpy_rebuild_iterations=1,
              variants=False)
    assert res["step_max_us"] >= res["step_p99_us"] >= res["step_median_us"] > 0
    assert res["targets"]["step_p99_us_max"] == 1000.0
    assert res["evaluators"]["sca"] == "model file panda_sca.npz"  # the campaign's SCA
    assert "floor" in res["constraints"]
    out = CliRunner().invoke(app, ["bench", "controller", "--iterations", "20",
                                   "--cvxpy-iterations", "2", "--cvxpy-rebuild-iterations", "1",
                                   "--no-variants"], env={"COLUMNS": "200"})
    assert out.exit_code == 0, out.output
    assert "p99 µs" in out.output and "max µs" in out.output
    assert "the campaign's models" in out.output
    res = json.loads(CliRunner().invoke(app, [
        "bench", "controller", "--iterations", "20", "--cvxpy-iterations", "1",
        "--cvxpy-rebuild-iterations", "1", "--no-variants", "--no-floor", "--json"]).stdout)
    assert "floor" not in res["constraints"] and res["step_max_us"] > 0

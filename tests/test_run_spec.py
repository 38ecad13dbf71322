"""The run specification (``RunSpec``) and registered constraints by name, end to end.

A constraint defined outside the package (``tests/ee_floor_constraint.py``, the worked example
of ``docs/constraints.md``: one file, one registry line) is used by name from ``simulate`` —
the Python API and the CLI (``--plugin FILE --constraint NAME:key=value``) — with nothing else
edited; the run keeps the end effector above its floor while the same run without it does not.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.errors import ConfigError
from boundary_learn.robot.profile import RobotProfile
from boundary_learn.simulation.runner import build_run, simulate
from boundary_learn.simulation.scenarios import get_scenario
from boundary_learn.simulation.spec import (
    ConstraintSpec,
    RunSpec,
    controller_constraints,
    run_spec,
)
from boundary_learn_cli.main import app

PLUGIN = Path(__file__).with_name("ee_floor_constraint.py")


def test_constraint_spec_parses_fields_and_refuses_malformed_text() -> None:
    c = ConstraintSpec.parse("floor:margin=0.03,points_per_link=3,table_min=0/-0.5/0.1")
    assert c.name == "floor"
    assert c.config == {"margin": 0.03, "points_per_link": 3, "table_min": (0, -0.5, 0.1)}
    assert ConstraintSpec.parse("singularity").config == {}
    assert ConstraintSpec.parse("x:flag=true,v=none").config == {"flag": True, "v": None}
    for bad in (":k=1", "floor:margin", "floor:=3"):
        with pytest.raises(ConfigError, match="--constraint"):
            ConstraintSpec.parse(bad)


def test_controller_constraints_order_and_unknown_names() -> None:
    inf = np.full(3, np.inf)
    names = controller_constraints(["floor", "singularity", "self_collision", "joint_limits"],
                                   velocity=np.ones(3), acceleration=inf,
                                   torque_rate=np.ones(3))
    # the built-in order (hard rows of C1, velocity, C2, …), then the others as given;
    # an acceleration limit known nowhere adds no rows
    assert names == ("joint_limits", "joint_velocity", "self_collision", "singularity",
                     "torque_rate", "floor")
    with pytest.raises(ConfigError, match=r"unknown constraint\(s\) 'nope'.*registered:.*floor"):
        controller_constraints(["joint_limits", "nope"])


def test_run_spec_replaces_and_validates() -> None:
    sc = get_scenario("sca-jl", "panda")
    spec = run_spec(sc, plant="pinocchio")
    assert isinstance(spec, RunSpec) and spec.plant == "pinocchio" and spec.scenario is sc
    assert run_spec(spec) is spec and run_spec(spec, plant="mujoco").plant == "mujoco"
    with pytest.raises(TypeError):
        run_spec(sc, plnat="mujoco")
    with pytest.raises(ConfigError, match="observer_gain"):
        RunSpec(sc, observer_gain=0.0)
    with pytest.raises(TypeError, match="RunSpec or a Scenario"):
        run_spec("sca-jl")  # type: ignore[arg-type]
    s2 = RunSpec(sc, constraints=(ConstraintSpec("floor", {"margin": 0.02}),
                                  ConstraintSpec("floor", {"z": -0.1})))
    assert s2.constraint_names() == (*sorted(sc.constraints), "floor")
    assert s2.constraint_configs() == {"floor": {"margin": 0.02, "z": -0.1}}


def _floor_scenario(robot: str, drop_m: float = 0.25):
    """A JL-only scenario whose attractor is ``drop_m`` below the home end-effector position."""
    prof = RobotProfile.bundled(robot)
    rb = prof.robot()
    sc = get_scenario("sca-jl", prof, robot=rb)
    home = np.asarray(prof.home_q(rb), dtype=float)
    x_home = rb.fk(home[None], [rb.end_effector])[0, 0, :3, 3]
    x_star = (float(x_home[0]), float(x_home[1]), float(x_home[2] - drop_m))
    sc = dataclasses.replace(sc, x_star=x_star, constraints=frozenset({"joint_limits"}),
                             q0=tuple(home)).with_duration(1.5)
    return prof, rb, sc, float(x_home[2])


@pytest.mark.parametrize("robot", ["panda", "ur5"])
def test_a_user_constraint_by_name_in_simulate(robot: str) -> None:
    import ee_floor_constraint  # noqa: F401  (registers "ee_floor")

    prof, rb, sc, z_home = _floor_scenario(robot)
    z_min = z_home - 0.1
    spec = RunSpec(sc, profile=prof, robot=rb, plant="pinocchio",
                   constraints=(ConstraintSpec.parse(f"ee_floor:z_min={z_min!r}"),))
    setup = build_run(spec)
    assert "ee_floor" in [b.name for b in setup.ctrl.barriers]
    on = simulate(spec)
    off = simulate(dataclasses.replace(spec, constraints=()))
    assert on.log["x"][:, 2].min() >= z_min - 1e-3
    assert off.log["x"][:, 2].min() < z_min - 0.03  # without it the DS pulls the EE through
    assert on.metrics["min_h"]["ee_floor"] >= -1e-3
    assert "ee_floor" in on.metrics["constraints"]
    assert on.metrics["added_constraints"] == [{"name": "ee_floor",
                                                "config": {"z_min": z_min}}]
    assert "added_constraints" not in off.metrics


def _cli(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "150"})


def test_cli_simulate_with_a_plugin_constraint(tmp_path: Path) -> None:
    _, _, _, z_home = _floor_scenario("panda")
    out = tmp_path / "run"
    r = _cli("simulate", "--scenario", "sca-jl", "--robot", "panda", "--duration", "0.3",
             "--plant", "pinocchio", "--no-plots", "--out", out, "--plugin", PLUGIN,
             "--constraint", f"ee_floor:z_min={z_home - 0.3}", "--constraint",
             "floor:margin=0.02")
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert {"ee_floor", "floor"} <= set(m["constraints"]) and "ee_floor" in m["min_h"]
    assert [c["name"] for c in m["added_constraints"]] == ["ee_floor", "floor"]


@pytest.mark.parametrize(("args", "message"), [
    (("--constraint", "no_such_row"), "no constraint is registered under that name"),
    (("--constraint", "floor:height=1"), "unknown field(s) height"),
    (("--constraint", "floor:margin"), "is not key=value"),
    (("--plugin", "no/such/file.py"), "no such file"),
    (("--plugin", "no_such_module_xyz"), "importing it failed"),
])
def test_cli_constraint_errors_are_one_line(tmp_path: Path, args: tuple[str, ...],
                                            message: str) -> None:
    out = tmp_path / "run"
    r = _cli("simulate", "--scenario", "sca-jl", "--robot", "panda", "--duration", "0.1",
             "--out", out, *args)
    assert r.exit_code != 0
    assert message in r.output and "Traceback" not in r.output
    assert not out.exists()  # nothing was written


def test_cli_campaign_with_a_plugin_constraint_in_worker_processes(tmp_path: Path) -> None:
    """The docs' example constraint by name in a campaign: both episodes run in spawned worker
    processes, which import the plugin themselves; the config records it."""
    out = tmp_path / "camp"
    r = _cli("campaign", "--episodes", 2, "--seed", 4, "--duration", 3, "--workers", 2,
             "--out", out, "--json", "--plugin", PLUGIN, "--constraint", "ee_floor:z_min=-0.2")
    assert r.exit_code == 0, r.output
    c = json.loads((out / "campaign.json").read_text())
    assert c["config"]["constraints"] == [{"name": "ee_floor", "config": {"z_min": -0.2}}]
    assert c["config"]["plugins"] == [str(PLUGIN)]
    assert len(c["fingerprint"]["plugins"][PLUGIN.name]) == 64  # the file's sha256
    for i in range(2):
        m = json.loads((out / f"episode-{i:04d}" / "metrics.json").read_text())
        assert "ee_floor" in m["constraints"] and {"floor", "self_collision"} <= set(
            m["constraints"])
        assert m["min_h"]["ee_floor"] >= -1e-3
        assert m["added_constraints"] == [{"name": "ee_floor", "config": {"z_min": -0.2}}]


def test_campaign_config_refuses_an_unregistered_constraint() -> None:
    from boundary_learn.errors import ConfigError
    from boundary_learn.simulation.campaign import CampaignConfig

    cfg = CampaignConfig(episodes=1, constraints=(ConstraintSpec("no_such_row"),))
    with pytest.raises(ConfigError, match="no constraint is registered"):
        cfg.validate()


def test_plugin_fingerprint_follows_the_file(tmp_path: Path) -> None:
    from boundary_learn.simulation.spec import plugin_fingerprint

    f = tmp_path / "mine.py"
    f.write_text("X = 1\n")
    a = plugin_fingerprint([str(f)])
    f.write_text("X = 2\n")
    b = plugin_fingerprint([str(f)])
    assert set(a) == {"mine.py"} and a != b


def test_cli_report_adds_a_plugin_constraint_to_the_constrained_runs(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    r = _cli("report", "--quick", "--out", out, "--plugin", PLUGIN, "--constraint",
             "ee_floor:z_min=-0.5")
    assert r.exit_code == 0, r.output
    for sc in ("sca-jl", "perturb"):
        on = json.loads((out / sc / "with" / "metrics.json").read_text())
        off = json.loads((out / sc / "without" / "metrics.json").read_text())
        assert "ee_floor" in on["constraints"] and on["min_h"]["ee_floor"] > 0
        assert on["added_constraints"] == [{"name": "ee_floor", "config": {"z_min": -0.5}}]
        assert off["constraints"] == ["joint_limits"] and "added_constraints" not in off


def test_plugin_paths_record_files_absolutely(tmp_path: Path, monkeypatch) -> None:
    from boundary_learn_cli._run import plugin_paths

    (tmp_path / "mine.py").write_text("X = 1\n")
    monkeypatch.chdir(tmp_path)
    assert plugin_paths(["mine.py", "json"]) == (str(tmp_path / "mine.py"), "json")
    assert plugin_paths(None) == ()


def test_a_constraint_override_is_what_the_metrics_report() -> None:
    """``--constraint external_collision:eps=0.05`` replaces C3's ε (the certified JSDF margin
    is then not added) and the metrics say so; the other ε stay the run's own."""
    sc = get_scenario("eca-jl", "panda").with_duration(0.05)
    base = simulate(RunSpec(sc, plant="pinocchio")).metrics
    over = simulate(RunSpec(sc, plant="pinocchio", constraints=(
        ConstraintSpec.parse("external_collision:eps=0.05"),))).metrics
    assert over["eps"]["external_collision"] == 0.05
    assert over["eps_external_collision"]["eps_m"] == 0.05
    assert not over["eps_external_collision"]["certified_margin_added"]
    assert base["eps"]["external_collision"] != 0.05
    assert {k: v for k, v in over["eps"].items() if k != "external_collision"} == {
        k: v for k, v in base["eps"].items() if k != "external_collision"}

"""Scenarios are one file each, registered by name: a new one (here defined in the test) is
placed on a robot without a profile table by its own default geometry, runs, and states its
own claims in the report's format; the bundled ones keep the report's order."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from boundary_learn.errors import ConfigError
from boundary_learn.simulation.scenarios import (
    BUNDLED,
    SCENARIO_NAMES,
    SCENARIO_TYPES,
    ScenarioType,
    get_scenario,
    register_scenario,
)
from boundary_learn.simulation.scenarios.core import v3

pytest.importorskip("mujoco")


def test_bundled_scenarios_in_report_order() -> None:
    assert SCENARIO_NAMES == ("sca-jl", "eca-jl", "eca-perturbed", "sa-jl", "all", "perturb")
    assert len(BUNDLED) == len(SCENARIO_NAMES)
    for name in SCENARIO_NAMES:
        t = SCENARIO_TYPES[name]
        assert t.geometry is not None and t.claims is not None, name
    assert [n for n in SCENARIO_NAMES if SCENARIO_TYPES[n].scale_forces_with_duration] == [
        "perturb"]


def _hold_geometry(robot: Any, home: np.ndarray, p: np.ndarray) -> dict[str, Any]:
    return {"x_star": v3(p + np.array([0.0, 0.0, -0.05]))}


def _hold_claims(on: dict[str, Any], off: dict[str, Any], add: Any) -> None:
    add("reaches x* within 2 cm", f"{on['final_position_error_m']:.4f} m",
        on["final_position_error_m"] <= 0.02)


def test_a_new_scenario_is_one_registration(panda) -> None:
    from boundary_learn.simulation.report import evaluate_claims
    from boundary_learn.simulation.runner import simulate

    typ = ScenarioType("ee-dip", "dip the EE 5 cm below home", 1.0, 0.5,
                       frozenset({"joint_limits", "self_collision"}),
                       geometry=_hold_geometry, claims=_hold_claims)
    register_scenario(typ)
    try:
        assert register_scenario(typ) is typ  # the same type again: a no-op
        with pytest.raises(ConfigError, match="already registered"):
            register_scenario(ScenarioType("ee-dip", "another", 1.0, 0.5, frozenset()))
        sc = get_scenario("ee-dip", "panda", robot=panda)  # no [scenarios.ee-dip] table
        x_home = panda.fk(np.asarray(sc.q0)[None], [panda.end_effector])[0, 0, :3, 3]
        assert np.allclose(sc.x_star, x_home + np.array([0.0, 0.0, -0.05]))
        on = simulate(sc.with_duration(0.5), plant="pinocchio", robot=panda)
        off = simulate(sc.with_duration(0.5).without_constraints(), plant="pinocchio",
                       robot=panda)
        claims = evaluate_claims("ee-dip", on.metrics, off.metrics)
        assert [c.claim for c in claims] == ["reaches x* within 2 cm",
                                             "joint limits never violated (with constraints)"]
        assert all(c.scenario == "ee-dip" for c in claims)
    finally:
        SCENARIO_TYPES.pop("ee-dip", None)


def test_a_scenario_without_default_geometry_needs_a_table(panda) -> None:
    register_scenario(ScenarioType("no-geo", "no default geometry", 1.0, 0.5,
                                   frozenset({"joint_limits"})))
    try:
        with pytest.raises(ConfigError, match=r"\[scenarios.no-geo\] table"):
            get_scenario("no-geo", "panda", robot=panda)
    finally:
        SCENARIO_TYPES.pop("no-geo", None)

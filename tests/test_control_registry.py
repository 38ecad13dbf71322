"""The constraint registry: every built-in type registered with a documented, validated config;
a constraint type added from outside the package (``ee_floor_constraint.py``: one file, one
registry line) is built by name and holds; the older keyword arguments of ``build_controller``
give the same controller as the names; one ECBF transform."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from control_arms import Arm
from ee_floor_constraint import EEFloorBarrier, EEFloorConfig

from boundary_learn.control import (
    CONSTRAINTS,
    ConstraintConfig,
    ConstraintConfigError,
    ControllerConfig,
    LinearDS,
    SingularityConfig,
    TanhMLPSCA,
    build_controller,
    config_from_controller,
    controller_for,
    ecbf_rows,
    register_constraint,
)
from boundary_learn.errors import BoundaryLearnError

BUILTIN = {"joint_limits", "joint_velocity", "joint_acceleration", "self_collision",
           "external_collision", "singularity", "torque_rate"}


def test_every_builtin_is_registered_with_a_documented_config() -> None:
    assert BUILTIN <= set(CONSTRAINTS)
    flat = {f.name for f in dataclasses.fields(ControllerConfig)}
    for name in BUILTIN:
        e = CONSTRAINTS[name]
        assert issubclass(e.config, ConstraintConfig) and e.name == name
        for field, _default, unit, doc in e.config.describe():
            assert doc, f"{name}.{field} has no documentation"
            assert unit is not None
        assert set(e.config.controller_fields.values()) <= flat  # maps onto real flat fields
        e.config()  # the defaults are valid
    assert CONSTRAINTS["torque_rate"].kind == "torque_box"


def test_config_validation_in_one_place() -> None:
    with pytest.raises(ConstraintConfigError, match=r"EEFloorConfig\.k1 must be > 0"):
        EEFloorConfig(k1=-1.0)
    with pytest.raises(ConstraintConfigError, match="curvature must be one of"):
        SingularityConfig(curvature="magic")
    with pytest.raises(ConstraintConfigError, match="must be a number"):
        EEFloorConfig(z_min="high")  # type: ignore[arg-type]
    with pytest.raises(ConstraintConfigError, match=r"ControllerConfig\.eps_sa"):
        ControllerConfig(eps_sa=float("nan"))  # reported under the flat field's name
    with pytest.raises(ConstraintConfigError, match=r"velocity_margin"):
        ControllerConfig(velocity_margin=1.5)
    e = ConstraintConfigError("x")
    assert isinstance(e, ValueError) and isinstance(e, BoundaryLearnError)


def test_flat_controller_config_reaches_the_constraint_configs() -> None:
    cfg = dataclasses.replace(ControllerConfig(), eps_sa=0.07, sa_weight=3.0, k_vel=30.0)
    sa = config_from_controller("singularity", cfg)
    assert isinstance(sa, SingularityConfig) and (sa.eps, sa.slack_weight) == (0.07, 3.0)
    assert config_from_controller("joint_velocity", cfg).k == 30.0  # type: ignore[attr-defined]


def test_toy_constraint_is_registered_by_its_module() -> None:
    e = CONSTRAINTS["ee_floor"]
    assert e.config is EEFloorConfig and e.kind == "barrier"
    assert e.module == "ee_floor_constraint"
    assert e.config.controller_fields == {}  # ControllerConfig does not know it: own defaults
    with pytest.raises(ConstraintConfigError, match="already registered"):
        register_constraint("ee_floor", EEFloorConfig, lambda c, x: None)


def test_toy_constraint_built_by_name_keeps_the_floor(a: Arm) -> None:
    """The DS pulls the end effector 0.25 m below its home height; a floor 0.1 m below home
    stops it there (and without the floor the arm goes through: the test can fail)."""
    x_home = a.x_home()
    z_min = float(x_home[2]) - 0.1
    ds = LinearDS(x_home + np.array([0.05, 0.0, -0.25]), 5.0)
    lows = []
    for names in (("joint_limits", "ee_floor", "singularity"), ("joint_limits", "singularity")):
        dyn, qp = controller_for(
            a.profile, ds, robot=a.robot, constraints=names,
            constraint_configs={"ee_floor": {"z_min": z_min}} if "ee_floor" in names else None)
        assert [b.name for b in qp.barriers][: len(names) - 1] == list(names[:-1])
        q, dq = a.home.copy(), np.zeros(a.n)
        low = np.inf
        for _ in range(1500):
            s = dyn.compute(q, dq)
            tau, diag = qp.step(s)
            assert diag.fallback_level == 0
            dq = dq + 1e-3 * dyn.forward_dynamics(q, dq, tau)
            q = q + 1e-3 * dq
            low = min(low, float(dyn.compute(q, dq).x[2]))
        lows.append(low)
        if "ee_floor" in names:
            assert "ee_floor" in diag.h and diag.h["ee_floor"][0] >= -1e-4
            floor = next(b for b in qp.barriers if b.name == "ee_floor")
            assert isinstance(floor, EEFloorBarrier)
            qp.reset()
            assert floor.resets == 1  # RCBFQP.reset reaches every barrier, no isinstance
    assert lows[0] >= z_min - 1e-4 and lows[0] < z_min + 0.01  # held at the floor
    assert lows[1] < z_min - 0.05  # without it, the arm goes below


def test_toy_barrier_rows_match_finite_differences(a: Arm, rng: np.random.Generator) -> None:
    dyn = a.dyn
    b = CONSTRAINTS["ee_floor"].build(EEFloorConfig(z_min=0.2), None)  # type: ignore[arg-type]
    for _ in range(3):
        q = a.home + rng.uniform(-0.3, 0.3, a.n)
        dq = rng.uniform(-1, 1, a.n)
        s = dyn.compute(q, dq)
        con = b.compute_qp_inequalities(s)
        tau = rng.uniform(-10, 10, a.n)
        ddq = s.mass_inverse @ (tau - s.bias)

        def z(t: float, q: np.ndarray = q, dq: np.ndarray = dq, ddq: np.ndarray = ddq) -> float:
            return float(dyn.frame_position(q + dq * t + 0.5 * ddq * t * t)[2]) - 0.2

        e = 1e-4
        hddot = (z(e) - 2 * z(0.0) + z(-e)) / e**2
        hdot = (z(1e-6) - z(-1e-6)) / 2e-6
        margin = hddot + b.k1 * z(0.0) + b.k2 * hdot
        np.testing.assert_allclose(con.G @ tau - con.h, -margin, atol=1e-4 * (1 + abs(margin)))


def test_legacy_keyword_arguments_equal_the_names(a: Arm, rng: np.random.Generator) -> None:
    dyn, lim = a.dyn, a.limits
    sca = TanhMLPSCA.random(dyn.joint_names, seed=1, value_at=a.home, value=3.0)
    jsdf = a.jsdf()
    obst = [(a.x_home() + np.array([0.2, 0.1, 0.0]), 0.05)]
    ds = LinearDS(a.x_home() + np.array([0.1, 0.1, -0.1]), 5.0)
    acc = np.where(np.isfinite(lim.acceleration), lim.acceleration, 10.0)
    common = dict(torque_limits=a.torque_limits(), lower=dyn.lower, upper=dyn.upper,
                  joint_names=dyn.joint_names, sca=sca, jsdf=jsdf, obstacles=obst,
                  velocity_limits=lim.velocity, torque_rate_limits=lim.torque_rate,
                  acceleration_limits=acc)
    old = build_controller(ds, **common)  # type: ignore[arg-type]
    names = ("joint_limits", "joint_velocity", "self_collision", "external_collision",
             "joint_acceleration", "singularity", "torque_rate")
    new = build_controller(ds, constraints=names, **common)  # type: ignore[arg-type]
    assert [b.name for b in old.barriers] == [b.name for b in new.barriers]
    assert old.torque_rate is not None and new.torque_rate is not None
    for _ in range(5):
        s = dyn.compute(a.home + rng.uniform(-0.2, 0.2, a.n), rng.uniform(-1, 1, a.n))
        t_old, _ = old.step(s)
        t_new, _ = new.step(s)
        np.testing.assert_array_equal(t_old, t_new)
    # the flags still leave constraints out
    few = build_controller(ds, torque_limits=a.torque_limits(), lower=dyn.lower,
                           upper=dyn.upper, singularity=False, joint_limits=False, sca=sca)
    assert [b.name for b in few.barriers] == ["self_collision"] and few.torque_rate is None


def test_assembled_rows_use_the_one_ecbf_transform(a: Arm, rng: np.random.Generator) -> None:
    dyn = a.dyn
    _, qp = controller_for(a.profile, LinearDS(a.x_home(), 5.0), robot=a.robot,
                           sca=TanhMLPSCA.random(dyn.joint_names, value_at=a.home, value=2.0))
    s = dyn.compute(a.home + rng.uniform(-0.2, 0.2, a.n), rng.uniform(-1, 1, a.n))
    prob = qp.assemble(s)
    G, rhs, _h, hdot = prob.rows
    for b, sl in zip(qp.barriers, prob.slices, strict=True):
        bv = b.evaluate(s)
        g1, r1, d1 = ecbf_rows(bv.grad, bv.h, bv.curvature, b.k1, b.k2, s)
        np.testing.assert_allclose(G[sl], g1, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(rhs[sl], r1, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(hdot[sl], d1, rtol=1e-13, atol=1e-13)


def test_bad_constraint_requests_are_one_line_errors(a: Arm) -> None:
    dyn = a.dyn
    ds = LinearDS(a.x_home(), 5.0)
    kw = dict(torque_limits=a.torque_limits(), lower=dyn.lower, upper=dyn.upper)
    with pytest.raises(ConstraintConfigError, match=r"unknown constraint 'nope'.*joint_limits"):
        build_controller(ds, constraints=("nope",), **kw)  # type: ignore[arg-type]
    with pytest.raises(ConstraintConfigError, match="needs an SCA evaluator"):
        build_controller(ds, constraints=("self_collision",), **kw)  # type: ignore[arg-type]
    with pytest.raises(ConstraintConfigError, match="not among"):
        build_controller(ds, constraints=("joint_limits",),  # type: ignore[arg-type]
                         constraint_configs={"ee_floor": EEFloorConfig()}, **kw)
    with pytest.raises(ConstraintConfigError, match="takes a EEFloorConfig"):
        build_controller(ds, constraints=("ee_floor",),  # type: ignore[arg-type]
                         constraint_configs={"ee_floor": SingularityConfig()}, **kw)
    with pytest.raises(ConstraintConfigError, match="unknown config field"):
        build_controller(ds, constraints=("ee_floor",),  # type: ignore[arg-type]
                         constraint_configs={"ee_floor": {"height": 1.0}}, **kw)
    with pytest.raises(ConstraintConfigError, match="not both"):
        build_controller(ds, constraints=("joint_limits",), singularity=False,  # type: ignore
                         **kw)
    with pytest.raises(ConstraintConfigError, match="more than once"):
        build_controller(ds, constraints=("joint_limits", "joint_limits"),  # type: ignore
                         **kw)
    with pytest.raises(ConstraintConfigError, match="torque_limits"):
        build_controller(ds, constraints=("joint_limits",), lower=dyn.lower, upper=dyn.upper)

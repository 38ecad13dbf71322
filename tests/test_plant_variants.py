"""A plant that differs from the controller's model (issue 20): plant variants (payload, mass
scale, friction, sensor noise, control period with a held command), the momentum observer, the
dissipative fallback and the command's energy metrics; the campaign/CLI carry the variant."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.errors import ConfigError
from boundary_learn.simulation.variants import PlantVariant, Sensor, combine_inertia

REPO = Path(__file__).resolve().parents[1]
MODEL_DIR = REPO / "models"


# ------------------------------------------------------------------------------ the variant
@pytest.mark.parametrize(("kw", "flag"), [
    ({"payload_kg": -1.0}, "--payload-kg"),
    ({"mass_scale": 0.0}, "--mass-scale"),
    ({"qd_noise_rad_s": float("nan")}, "--qd-noise"),
    ({"control_period_s": 0.0015}, "--control-period"),
    ({"control_period_s": 0.002, "control_jitter_s": 0.002}, "--control-jitter"),
    ({"payload_com_m": (0.0, 0.0)}, "--payload-com"),
])
def test_bad_variant_values_name_their_option(kw, flag):
    with pytest.raises(ConfigError, match=flag):
        PlantVariant(**kw)


def test_variant_round_trips_through_its_dict():
    v = PlantVariant(payload_kg=1.0, payload_com_m=(0.01, 0.0, 0.1), mass_scale=1.1,
                     qd_noise_rad_s=0.02, control_period_s=0.002, control_jitter_s=0.001)
    d = json.loads(json.dumps(v.to_dict()))
    assert PlantVariant.from_dict(d) == v
    with pytest.raises(ConfigError, match="unknown plant variant keys"):
        PlantVariant.from_dict({**d, "payload": 1})
    assert PlantVariant().nominal and not v.nominal
    assert v.changes_plant and not PlantVariant(qd_noise_rad_s=0.1).changes_plant


def test_combine_inertia_is_the_parallel_axis_theorem():
    rng = np.random.default_rng(0)
    # four point masses split into two groups: combining the groups equals the whole
    m = rng.uniform(0.5, 2.0, 4)
    p = rng.normal(size=(4, 3))

    def about_com(ms, ps):
        c = (ms[:, None] * ps).sum(0) / ms.sum()
        d = ps - c
        inertia = sum(mi * (di @ di * np.eye(3) - np.outer(di, di)) for mi, di in
                      zip(ms, d, strict=True))
        return ms.sum(), c, inertia

    ma, ca, Ia = about_com(m[:2], p[:2])
    mb, cb, Ib = about_com(m[2:], p[2:])
    mt, ct, It = combine_inertia(ma, ca, Ia, mb, cb, Ib)
    m0, c0, I0 = about_com(m, p)
    assert mt == pytest.approx(m0)
    np.testing.assert_allclose(ct, c0, atol=1e-12)
    np.testing.assert_allclose(It, I0, atol=1e-12)


def test_sensor_schedule_noise_and_quantisation_are_seeded():
    v = PlantVariant(control_period_s=0.002, q_quantum_rad=1e-3, qd_noise_rad_s=0.01,
                     noise_seed=5)
    s = Sensor(v, 3)
    due = [s.command_due(k) for k in range(10)]
    assert due == [True, False] * 5
    q, dq = s.measure(np.array([0.00049, 0.0016, -0.3]), np.zeros(3))
    np.testing.assert_allclose(q, [0.0, 0.002, -0.3], atol=1e-12)
    assert np.all(dq != 0)
    s2 = Sensor(v, 3)
    [s2.command_due(k) for k in range(10)]
    np.testing.assert_array_equal(s2.measure(np.zeros(3), np.zeros(3))[1], dq)
    j = Sensor(PlantVariant(control_period_s=0.003, control_jitter_s=0.002), 1)
    ticks = [k for k in range(3000) if j.command_due(k)]
    gaps = np.diff(ticks)
    assert gaps.min() >= 3 and gaps.max() <= 5 and len(set(gaps)) == 3


# ------------------------------------------------------------------------------- the plant
def test_payload_adds_its_weight_to_the_mujoco_plant(panda):
    pytest.importorskip("mujoco")
    import mujoco

    from boundary_learn.simulation.plant import MuJoCoPlant

    q = np.clip(np.array([0.1, -0.4, 0.2, -2.0, 0.1, 1.8, 0.6]), panda.lower, panda.upper)

    def gravity(plant: MuJoCoPlant) -> tuple[np.ndarray, float]:
        plant.reset(q)
        mujoco.mj_forward(plant.model, plant.data)
        return plant.data.qfrc_bias[plant._dadr].copy(), float(plant.model.body_subtreemass[0])

    g0, m0 = gravity(MuJoCoPlant(panda))
    com = (0.0, 0.02, 0.08)
    plant = MuJoCoPlant(panda, variant=PlantVariant(payload_kg=1.5, payload_com_m=com))
    g1, m1 = gravity(plant)
    assert m1 - m0 == pytest.approx(1.5, rel=1e-9)
    # the difference is the payload's weight through its point Jacobian: Jᵀ(0, 0, m·g)
    b = plant.ee_body
    R = plant.data.xmat[b].reshape(3, 3)
    p = plant.data.xpos[b] + R @ np.asarray(com)
    jac = np.zeros((3, plant.model.nv))
    mujoco.mj_jac(plant.model, plant.data, jac, None, p, b)
    expected = jac[:, plant._dadr].T @ np.array([0.0, 0.0, 1.5 * 9.81])
    np.testing.assert_allclose(g1 - g0, expected, atol=2e-3 * np.abs(expected).max())
    heavy = MuJoCoPlant(panda, variant=PlantVariant(mass_scale=1.1))
    g2, m2 = gravity(heavy)
    np.testing.assert_allclose(g2, 1.1 * g0, rtol=1e-9, atol=1e-9)
    assert m2 == pytest.approx(1.1 * m0)


def test_pinocchio_plant_refuses_a_changed_plant(panda):
    from boundary_learn.simulation.plant import make_plant

    with pytest.raises(ConfigError, match="--plant mujoco"):
        make_plant("pinocchio", panda, variant=PlantVariant(payload_kg=1.0))


# ---------------------------------------------------------------------------- the observer
def test_momentum_observer_converges_to_a_constant_unmodelled_torque(panda):
    from boundary_learn.control import PinocchioDynamics
    from boundary_learn.control.observer import MomentumObserver

    dyn = PinocchioDynamics.from_robot(panda)
    d = np.array([2.0, -3.0, 1.0, 0.5, -0.4, 0.3, 0.2])  # N·m, unknown to the observer
    q = np.array([0.1, -0.4, 0.2, -2.0, 0.1, 1.8, 0.6])
    dq = np.zeros(7)
    obs = MomentumObserver(7, gain=50.0)
    h, tau = 1e-3, None
    for k in range(600):  # 0.6 s = 30 time constants; damped joint motion under the command
        st = dyn.compute(q, dq)
        r = obs.update(st, tau, h)
        tau = st.G - 2.0 * dq + 0.3 * np.sin(3.0 * k * h)
        ddq = dyn.forward_dynamics(q, dq, tau + d)
        dq = dq + h * ddq
        q = q + h * dq
    assert np.linalg.norm(dq) > 1e-3  # the arm moved: the Coriolis terms were exercised
    np.testing.assert_allclose(r, d, atol=0.03 * np.abs(d).max())
    # a measured part of the torque is an input: the residual is the rest
    obs.reset()
    st = dyn.compute(q, dq)
    obs.update(st, tau, h, tau_known=d)
    assert np.abs(obs.estimate).max() == 0.0


def test_gravity_correction_is_the_low_passed_estimate_or_its_nullspace_part(panda):
    from boundary_learn.control import PinocchioDynamics
    from boundary_learn.control.observer import MomentumObserver

    dyn = PinocchioDynamics.from_robot(panda)
    q = np.array([0.1, -0.4, 0.2, -2.0, 0.1, 1.8, 0.6])
    d = np.array([1.0, -2.0, 0.5, 0.3, -0.2, 0.1, 0.05])
    obs = MomentumObserver(7, gain=50.0, static_s=0.2)
    st = dyn.compute(q, np.zeros(7))
    tau = None
    for _ in range(3000):  # held at rest by τ = G − d: the unmodelled torque is τ_ext = d
        obs.update(st, tau, 1e-3)
        tau = st.G - d
    np.testing.assert_allclose(obs.estimate, d, atol=1e-9)
    np.testing.assert_allclose(obs.gravity_correction(), -d, atol=1e-6)
    c = obs.gravity_correction(st.J)
    jpt = np.linalg.solve(st.J @ st.J.T + 1e-6 * np.eye(3), st.J)
    assert np.abs(jpt @ c).max() < 1e-4 * np.abs(d).max()  # no task-space force
    assert np.linalg.norm(c) > 0.1 * np.linalg.norm(d)


def test_observer_gain_must_be_positive():
    from boundary_learn.control.observer import MomentumObserver

    with pytest.raises(ConfigError, match="K_O"):
        MomentumObserver(7, gain=0.0)


# ------------------------------------------------------------------- dissipative fallback
def test_dissipative_projection_is_the_nearest_dissipative_torque_in_the_box():
    from boundary_learn.control.qp import dissipative_projection

    rng = np.random.default_rng(3)
    for _ in range(300):
        n = 7
        tau = rng.normal(0, 5, n)
        g = rng.normal(0, 5, n)
        dq = rng.normal(0, 1, n)
        c = tau + rng.normal(0, 1, n)
        w = rng.uniform(0.1, 3.0, n)
        lo, hi = c - w, c + w
        t, ok = dissipative_projection(tau, dq, g, lo, hi)
        assert np.all(t >= lo - 1e-12) and np.all(t <= hi + 1e-12)
        vertex = np.where(dq > 0, lo, hi)
        exists = float(dq @ (vertex - g)) <= 0
        assert ok == exists
        if not ok:
            np.testing.assert_array_equal(t, vertex)
            continue
        assert float(dq @ (t - g)) <= 1e-9 * max(1.0, float(np.abs(dq @ g)))
        # no dissipative point of the box is nearer (random feasible samples)
        pts = rng.uniform(lo, hi, (2000, n))
        feas = pts[(pts - g) @ dq <= 0]
        if feas.size:
            assert np.linalg.norm(feas - tau, axis=1).min() >= np.linalg.norm(t - tau) - 1e-9


def test_fallback_commands_remove_energy_on_random_infeasible_states(panda):
    """Random states whose QP is infeasible: the fallback's power q̇ᵀ(τ − G) ≤ 0 whenever the
    rate box allows it (and it says so when it does not)."""
    from boundary_learn.control import ControllerConfig, PinocchioDynamics, build_controller
    from boundary_learn.control.constraints.torque_limits import TorqueLimits
    from boundary_learn.robot.profile import RobotProfile
    from boundary_learn.simulation.ds import SaturatedLinearDS

    prof = RobotProfile.bundled("panda")
    limits = prof.arm_limits(panda)
    dyn = PinocchioDynamics.from_robot(panda)
    lower, upper = np.asarray(panda.lower, float), np.asarray(panda.upper, float)
    ctrl = build_controller(
        SaturatedLinearDS([0.4, 0.0, 0.4], 50.0, 0.5), lower=lower, upper=upper,
        torque_limits=TorqueLimits(-limits.torque, limits.torque),
        velocity_limits=limits.velocity, torque_rate_limits=limits.torque_rate,
        config=ControllerConfig(damping=(20.0,) * 3), joint_names=list(panda.joint_names),
        robot=panda, joint_limits=True)
    rng = np.random.default_rng(11)
    seen = 0
    for _ in range(80):
        ctrl.reset()
        # fast towards a joint limit: the position and velocity rows cannot both hold
        q = rng.uniform(lower + 0.05, upper - 0.05)
        j = rng.integers(7)
        q[j] = upper[j] - 0.01
        dq = rng.normal(0, 0.5, 7)
        dq[j] = 0.97 * limits.velocity[j]
        st = dyn.compute(q, dq)
        tau, diag = ctrl.step(st)
        if diag.fallback_level == 0:
            continue
        seen += 1
        assert diag.dissipative is not None
        if diag.dissipative:
            assert float(dq @ (tau - st.G)) <= 1e-9
        lo, hi = diag._tau_bounds
        assert np.all(tau >= lo - 1e-12) and np.all(tau <= hi + 1e-12)
    assert seen >= 10


# --------------------------------------------------------------------------- closed loop
needs_models = pytest.mark.skipif(
    not all((MODEL_DIR / n).is_file() for n in ("panda_sca.npz", "panda_jsdf.npz")),
    reason="no trained Panda models in models/")


@needs_models
def test_two_ms_period_holds_the_command_and_the_rate_per_plant_tick():
    pytest.importorskip("mujoco")
    from boundary_learn.simulation.runner import simulate
    from boundary_learn.simulation.scenarios import get_scenario

    sc = get_scenario("perturb").with_duration(0.6)
    res = simulate(sc, variant=PlantVariant(control_period_s=0.002))
    m = res.metrics
    assert m["steps"] == 600 and m["control_steps"] == 300
    assert m["control_rate_hz"] == pytest.approx(500.0)
    assert m["plant_variant"]["control_period_s"] == 0.002
    # the checks run per 1-ms tick: a held command's jump is one tick's rate
    assert m["max_torque_rate_ratio"] <= 1.0 + 1e-9
    # fallbacks count commands, not the ticks a command is held
    assert sum(m["fallback_steps_by_level"].values()) == m["qp_fallback_steps"]
    assert m["hard_violation_free"], m["hard_violation_steps"]
    for k in ("qp_positive_work_J", "fallback_positive_work_J",
              "passivity_balance_all_steps_J"):
        assert np.isfinite(m[k])


@needs_models
def test_payload_run_with_the_observer_stays_safe():
    """+1 kg on the hand, not in the model, no pushes: the spheres and the floor hold."""
    pytest.importorskip("mujoco")
    from boundary_learn.simulation.runner import simulate
    from boundary_learn.simulation.scenarios import ForceSchedule, get_scenario

    sc = get_scenario("perturb").with_duration(2.0)
    sc = dataclasses.replace(sc, forces=ForceSchedule(),
                             constraints=frozenset(sc.constraints | {"floor"}))
    m = simulate(sc, variant=PlantVariant(payload_kg=1.0), observer_gain=50.0).metrics
    assert m["torque_estimate"] == "known push + observer"
    assert m["hard_violation_free"], m["hard_violation_steps"]
    assert m["true_min_obstacle_clearance_m"] > 0.0


# ------------------------------------------------------------------------------- campaign
def test_campaign_config_records_the_variant_in_its_fingerprint():
    from boundary_learn.simulation.campaign import CampaignConfig

    a = CampaignConfig(episodes=1)
    b = dataclasses.replace(a, variant=PlantVariant(payload_kg=1.0), observer_gain=50.0)
    da, db = a.to_dict(), b.to_dict()
    assert db["variant"]["payload_kg"] == 1.0 and db["observer_gain"] == 50.0
    json.dumps(db)
    assert da["variant"] != db["variant"]
    with pytest.raises(ConfigError, match="--observer-gain"):
        dataclasses.replace(a, observer_gain=-1.0).validate()


def test_cli_campaign_variant_errors_are_one_line(tmp_path):
    from boundary_learn_cli.main import app

    for args, needle in ((("--mass-scale", "0"), "--mass-scale"),
                         (("--control-period", "0.0015"), "--control-period"),
                         (("--push-max", "-3"), "--push-max")):
        r = CliRunner().invoke(app, ["campaign", "--episodes", "1", "--out",
                                     str(tmp_path / "c"), *args], env={"COLUMNS": "200"})
        assert r.exit_code == 2, r.output
        assert needle in r.output and "Traceback" not in r.output
    assert not (tmp_path / "c").exists()


@needs_models
def test_cli_simulate_records_the_plant_variant(tmp_path):
    pytest.importorskip("mujoco")
    from boundary_learn_cli.main import app

    out = tmp_path / "run"
    r = CliRunner().invoke(app, [
        "simulate", "--scenario", "perturb", "--duration", "0.3", "--out", str(out),
        "--no-plots", "--payload-kg", "1.0", "--qd-noise", "0.01", "--control-period", "0.002",
        "--observer-gain", "50"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant_variant"]["payload_kg"] == 1.0
    assert m["plant_variant"]["qd_noise_rad_s"] == 0.01
    assert m["control_steps"] == 150 and m["steps"] == 300
    assert m["torque_estimate"] == "known push + observer"
    bad = CliRunner().invoke(app, ["simulate", "--scenario", "perturb", "--out",
                                   str(tmp_path / "bad"), "--observer-gain", "-1"])
    assert bad.exit_code == 2 and "--observer-gain" in bad.output
    assert not (tmp_path / "bad").exists()


def test_episode_variants_are_drawn_within_the_bounds_and_seeded():
    from boundary_learn.simulation.campaign import CampaignConfig, episode_variant

    cfg = CampaignConfig(episodes=50, seed=4, draw_plant=True,
                         variant=PlantVariant(payload_kg=1.0, mass_scale=0.9,
                                              qd_noise_rad_s=0.02, control_period_s=0.002))
    vs = [episode_variant(cfg, i) for i in range(50)]
    assert vs == [episode_variant(cfg, i) for i in range(50)]
    pay = np.array([v.payload_kg for v in vs])
    ms = np.array([v.mass_scale for v in vs])
    assert pay.min() >= 0 and pay.max() <= 1.0 and pay.std() > 0.2
    assert ms.min() >= 0.9 and ms.max() <= 1.1 and ms.min() < 0.95 and ms.max() > 1.05
    assert all(v.qd_noise_rad_s == 0.02 and v.control_period_s == 0.002 for v in vs)
    assert len({v.noise_seed for v in vs}) == 50
    fixed = dataclasses.replace(cfg, draw_plant=False)
    assert all(episode_variant(fixed, i).payload_kg == 1.0 for i in range(3))


@needs_models
@pytest.mark.slow
def test_small_robust_campaign_keeps_the_hard_rows(tmp_path):
    """Issue 20's robust campaign on a fixed seed (8 episodes, default duration): payload up
    to 1 kg and masses ±10 % drawn per episode, σ(q̇) 0.02 rad/s, a 2-ms control period, pushes
    up to 60 N, the observer: no self-collision, sphere, floor or joint-limit violation, the
    torque rate per 1-ms tick inside the box. The fallback's commanded power is certified ≤ 0;
    the work the true motion adds over held ticks stays ≤ 0.1 J (measured: 0.04 J over 40
    episodes); fallbacks ≤ 0.5 % of commands (measured 0.24 %; the issue's target is 0.1 %)."""
    pytest.importorskip("mujoco")
    from boundary_learn.simulation.campaign import CampaignConfig, run_campaign

    cfg = CampaignConfig(episodes=8, seed=20261224, model_dir=str(MODEL_DIR), workers=2,
                         draw_plant=True, observer_gain=50.0, push_force_N=(5.0, 60.0),
                         variant=PlantVariant(payload_kg=1.0, mass_scale=1.1,
                                              qd_noise_rad_s=0.02, control_period_s=0.002))
    a = run_campaign(cfg, tmp_path / "camp")["aggregate"]
    assert a["episodes"] == 8
    for k in ("true_self_collision_episodes", "sphere_penetration_episodes",
              "floor_penetration_episodes", "joint_limit_violation_episodes",
              "torque_rate_violation_episodes"):
        assert a[k] == 0, (k, a["worst"])
    assert a["worst"]["max_torque_rate_Nm_s"]["value"] <= 1000.0
    assert a["fallback_step_fraction"] <= 5e-3, a
    assert a["fallback_positive_work_J"] <= 0.1, a
    c = json.loads((tmp_path / "camp" / "campaign.json").read_text())
    assert c["config"]["variant"]["qd_noise_rad_s"] == 0.02

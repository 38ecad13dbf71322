"""JSDF certification (boundary_learn.certify.jsdf): the over-estimation of distance near each
link against exact geometry, the certified C3 margin in the model file, the controller's use of
it, and the warning / failed claim when a run's true sphere clearance goes negative."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.certify import write_certification
from boundary_learn.certify.jsdf import band_points, certify_jsdf, covers_radius
from boundary_learn.export import load_model, read_model_file, write_model_file
from boundary_learn_cli.main import app

MODELS = Path(__file__).resolve().parent.parent / "models"
COMPACT = MODELS / "panda_jsdf_compact.npz"
runner = CliRunner()


@pytest.fixture(scope="module")
def panda():
    from boundary_learn.robot import RobotModel

    return RobotModel.from_preset("panda")


def _biased_copy(src: Path, out: Path, bias_m: float) -> Path:
    """A copy of a structured JSDF whose every link network says ``bias_m`` more (m)."""
    meta, arrays = read_model_file(src)
    arrays = dict(arrays)
    for i in range(len(meta["link_names"])):
        last = max(int(k.split("/b")[1]) for k in arrays if k.startswith(f"link{i}/b"))
        arrays[f"link{i}/b{last}"] = arrays[f"link{i}/b{last}"] + bias_m
    meta = {k: v for k, v in meta.items() if k not in ("array_sha256", "meta_sha256")}
    write_model_file(out, arrays, meta)  # keeps the source's certification, of other weights
    return out


def _uncertified_copy(src: Path, out: Path) -> Path:
    meta, arrays = read_model_file(src)
    drop = ("array_sha256", "meta_sha256", "certification")
    write_model_file(out, arrays, {k: v for k, v in meta.items() if k not in drop})
    return out


def test_band_points_are_at_their_exact_distance(panda):
    from boundary_learn.sampling.jsdf import body_geometry

    body = body_geometry(panda)[3]
    p, d = band_points(body, 500, 0.01, 0.05, np.random.default_rng(0))
    assert p.shape == (500, 3) and d.shape == (500,)
    assert d.min() >= 0.01 and d.max() <= 0.05
    np.testing.assert_allclose(body.sdf(p), d)


def test_certify_compact_model_small_n(panda):
    m = load_model(COMPACT)
    c = certify_jsdf(m, panda, n=300, band_max_m=0.12, seed=1)
    d = c.to_dict()
    assert d["kind"] == "jsdf" and list(d["per_link"]) == m.link_names
    assert c.n == 300 * m.n_links
    worst = max(s["max_over_estimation_m"] for s in d["per_link"].values())
    assert c.margin == pytest.approx(max(worst, 0.0)) and c.max_over_estimation_m == worst
    # the shipped compact model is accurate to a few mm near the links (model card: near max
    # error ≤ 1.1 cm); the margin is that scale, not zero and not centimetres
    assert 0.0005 < c.margin < 0.012
    assert c.exceed_ub95 == pytest.approx(1 - 0.05 ** (1 / 300))
    for s in d["per_link"].values():
        lo, hi = s["true_distance_m"]
        assert 0.0 <= lo and hi <= 0.12 and s["n"] == 300
        q = s["over_estimation_quantiles_m"]
        assert q["p50"] <= q["p90"] <= q["p99"] <= q["p99.9"] <= s["max_over_estimation_m"]
    assert sum(b["n"] for b in d["by_distance"]) == c.n
    assert d["by_distance"][0]["from_m"] == 0.0 and d["by_distance"][-1]["to_m"] == 0.12
    # seeded: the same seed gives the same certification
    again = certify_jsdf(m, panda, n=300, band_max_m=0.12, seed=1)
    assert again.margin == c.margin
    assert covers_radius(d, 0.1) and not covers_radius(d, 0.13) and not covers_radius(None, 0)


def test_over_estimation_direction(panda, tmp_path):
    """A model that says 5 cm more than the original everywhere over-estimates by exactly 5 cm
    more on the same samples; one that says less lowers the margin."""
    m = load_model(COMPACT)
    base = certify_jsdf(m, panda, n=200, seed=2)
    up = certify_jsdf(load_model(_biased_copy(COMPACT, tmp_path / "up.npz", 0.05)), panda,
                      n=200, seed=2)
    assert up.max_over_estimation_m == pytest.approx(base.max_over_estimation_m + 0.05,
                                                     abs=1e-9)
    down = certify_jsdf(load_model(_biased_copy(COMPACT, tmp_path / "dn.npz", -0.05)), panda,
                        n=200, seed=2)
    assert down.max_over_estimation_m < 0 and down.margin == 0.0


def test_write_reload_card_and_the_controllers_eps(panda, tmp_path):
    from boundary_learn.export.card import model_card
    from boundary_learn.simulation.runner import build_run
    from boundary_learn.simulation.scenarios import get_scenario

    model = _uncertified_copy(COMPACT, tmp_path / "j.npz")
    assert load_model(model).certified_margin is None
    # the shipped file is certified; a copy with other weights does not inherit that
    assert load_model(COMPACT).certified_margin is not None
    assert load_model(_biased_copy(COMPACT, tmp_path / "b.npz", 0.01)).certified_margin is None
    c = certify_jsdf(load_model(model), panda, n=150, seed=0)
    write_certification(model, c.to_dict())
    ev = load_model(model)
    assert ev.certified_margin == pytest.approx(c.margin)
    assert "Certified C3 margin" in model_card(model)
    sc = get_scenario("eca-jl", "panda", robot=panda).with_duration(0.01)
    setup = build_run(sc, robot=panda, profile="panda", jsdf_model=model)
    assert setup.cfg.eps_eca == pytest.approx(0.02 + c.margin)
    info = setup.eca_margin
    assert info["certified_margin_added"] and info["band_covers_sphere_radii"]
    assert info["certified_model_margin_m"] == pytest.approx(c.margin)
    plain = build_run(sc, robot=panda, profile="panda",
                      jsdf_model=_uncertified_copy(COMPACT, tmp_path / "u.npz"))
    assert plain.cfg.constraint_config("external_collision").eps == 0.02
    assert plain.eca_margin["certified_model_margin_m"] is None


def test_clearance_warning_text():
    from boundary_learn.simulation.runner import sphere_clearance_warning

    m = {"constrained": True, "constraints": ["external_collision", "joint_limits"],
         "true_min_obstacle_clearance_m": -0.052, "steps": 3000,
         "true_sphere_penetration_steps": 1332, "eps": {"external_collision": 0.02},
         "true_min_obstacle_clearance_per_link_m": {"wrist_3_link": -0.052, "ee_link": 0.1},
         "model_files": {"jsdf": "ur10_jsdf.npz"},
         "eps_external_collision": {"certified_model_margin_m": None}}
    w = sphere_clearance_warning(m)
    assert w is not None and "\n" not in w
    assert "wrist_3_link went 5.2 cm inside" in w and "1332 of 3000" in w
    assert "no certified margin" in w and "certify ur10_jsdf.npz --write" in w
    m["eps_external_collision"] = {"certified_model_margin_m": 0.01,
                                   "band_covers_sphere_radii": False,
                                   "certified_band_m": [0.0, 0.05]}
    assert "--band" in sphere_clearance_warning(m)
    assert sphere_clearance_warning(dict(m, true_min_obstacle_clearance_m=0.001)) is None
    assert sphere_clearance_warning(dict(m, constrained=False)) is None


def test_cli_certify_jsdf_out_and_errors(tmp_path):
    out = tmp_path / "cert.npz"
    before = COMPACT.read_bytes()
    r = runner.invoke(app, ["certify", str(COMPACT), "--n", "100", "--band", "0.1", "--out",
                            str(out), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["kind"] == "jsdf" and d["config"]["band_max_m"] == 0.1
    assert read_model_file(out)[0]["certification"]["margin"] == d["margin"]
    assert COMPACT.read_bytes() == before  # --out leaves the model as it is
    assert load_model(out).certified_margin == pytest.approx(d["margin"])
    r = runner.invoke(app, ["certify", str(COMPACT), "--n", "100", "--out", str(out)])
    assert r.exit_code == 2 and "--force" in r.output
    for args, needle in ((["--band", "-0.1"], "--band"), (["--band", "inf"], "--band"),
                         (["--band", "3"], "at most 1"), (["--n", "0"], "--n"),
                         (["--no-search"], "--no-search applies only"),
                         (["--n-search", "10"], "--n-search applies only")):
        r = runner.invoke(app, ["certify", str(COMPACT), "--n", "50", *args])
        assert r.exit_code == 2, (args, r.output)
        assert needle in r.output and r.output.count("\n") == 1 and "Traceback" not in r.output
    r = runner.invoke(app, ["certify", str(MODELS / "panda_sca.npz"), "--band", "0.1"])
    assert r.exit_code == 2 and "JSDF models only" in r.output


def test_simulate_warns_when_the_sphere_is_entered_and_the_margin_prevents_it(tmp_path):
    """A JSDF that over-estimates every distance by 20 cm lets the arm into the ball (one
    warning line, the claim fails); certified, its margin keeps the arm out."""
    from boundary_learn.simulation.report import evaluate_claims

    bad = _biased_copy(COMPACT, tmp_path / "bad.npz", 0.20)
    r = runner.invoke(app, ["simulate", "--scenario", "eca-jl", "--jsdf-model", str(bad),
                            "--no-plots", "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    warns = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warns) == 1 and "inside a sphere" in warns[0] and "no certified margin" in warns[0]
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["true_min_obstacle_clearance_m"] < 0
    assert not evaluate_claims("eca-jl", m, m)[0].passed
    r = runner.invoke(app, ["certify", str(bad), "--n", "200", "--write"])
    assert r.exit_code == 0, r.output
    margin = read_model_file(bad)[0]["certification"]["margin"]
    assert margin > 0.19
    r = runner.invoke(app, ["simulate", "--scenario", "eca-jl", "--jsdf-model", str(bad),
                            "--no-plots", "--out", str(tmp_path / "run2")])
    assert r.exit_code == 0, r.output
    assert "warning:" not in r.stderr
    m = json.loads((tmp_path / "run2" / "metrics.json").read_text())
    assert m["eps"]["external_collision"] == pytest.approx(0.02 + margin)
    assert m["eps_external_collision"]["certified_margin_added"]
    assert m["true_min_obstacle_clearance_m"] >= 0


@pytest.mark.slow
def test_ur10_all_is_safe_or_warned_and_certified_keeps_the_clearance(tmp_path):
    """Issue 21's UR10 case at small scale: a profile from `robot init`, a small SCA and a
    poorly trained JSDF, `simulate --scenario all`: without a certification the run is safe or
    warns (one line, exit 0, the claim fails); `certify --write` stores the margin, and the run
    with it adds the margin to C3's ε and keeps the true sphere clearance ≥ 0."""
    from boundary_learn.robot.assets import example_robot_data_root

    urdf = (example_robot_data_root() / "robots" / "ur_description" / "urdf"
            / "ur10_joint_limited_robot.urdf")
    prof = tmp_path / "ur10.toml"

    def run(*args: object):
        r = runner.invoke(app, [str(a) for a in args])
        assert r.exit_code == 0, f"{' '.join(map(str, args))}\n{r.output}"
        return r

    run("robot", "init", "--urdf", urdf, "--out", prof)
    p = ["--profile", prof]
    run("sample", "self-collision", *p, "--n", 3000, "--strategy", "boundary", "--seed", 0,
        "--workers", 1, "--out", tmp_path / "sca")
    run("sample", "jsdf", *p, "--configs", 20, "--points-per-config", 400, "--seed", 0,
        "--workers", 1, "--out", tmp_path / "jsdf")
    run("train", "sca", "--data", tmp_path / "sca", "--out", tmp_path / "sca.npz", "--arch",
        "16,16", "--epochs", 3, "--batch-size", 512, *p)
    run("train", "jsdf", "--data", tmp_path / "jsdf", "--out", tmp_path / "jsdf.npz", "--arch",
        "16,16", "--epochs", 4, "--batch-size", 2048, *p)

    def simulate(tag: str) -> tuple[dict, list[str]]:
        r = run("simulate", "--scenario", "all", *p, "--sca-model", tmp_path / "sca.npz",
                "--jsdf-model", tmp_path / "jsdf.npz", "--duration", 1.5, "--no-plots",
                "--out", tmp_path / tag)
        warns = [ln for ln in r.stderr.splitlines()
                 if ln.startswith("warning:") and "inside a sphere" in ln]
        return json.loads((tmp_path / tag / "metrics.json").read_text()), warns

    from boundary_learn.simulation.report import evaluate_claims

    for tag in ("plain", "certified"):
        if tag == "certified":
            run("certify", tmp_path / "jsdf.npz", *p, "--n", 2000, "--write")
        m, warns = simulate(tag)
        clr = m["true_min_obstacle_clearance_m"]
        claim = next(c for c in evaluate_claims("all", m, m) if "all constraints" in c.claim)
        if clr < 0:  # never silent: one warning line, the claim fails
            assert len(warns) == 1 and not claim.passed
        else:
            assert not warns
        info = m["eps_external_collision"]
        if tag == "certified":
            margin = read_model_file(tmp_path / "jsdf.npz")[0]["certification"]["margin"]
            assert info["certified_margin_added"]
            assert m["eps"]["external_collision"] == pytest.approx(0.02 + margin)
            # measured: uncertified −4.5 cm (warned); certified ε* ≈ 30 cm, +23 cm clearance
            assert clr >= 0
        else:
            assert info["certified_model_margin_m"] is None


def test_every_claim_with_a_sphere_fails_when_the_sphere_is_entered():
    from boundary_learn.simulation.report import evaluate_claims

    on = {"true_min_self_distance_m": 0.05, "joint_limit_violations": 0,
          "min_joint_limit_margin_rad": 0.2, "final_position_error_m": 0.001,
          "min_manipulability": 0.2, "eps": {"singularity": 0.1}, "passivity_min_balance_J": 0.0,
          "passive_fraction": 0.5, "obstacles": [{"centre_m": [0, 0, 0], "radius_m": 0.1}],
          "true_min_obstacle_centre_distance_m": 0.095, "true_min_obstacle_clearance_m": -0.005}
    off = dict(on, true_min_obstacle_centre_distance_m=0.05)
    for name, key in (("eca-jl", "ball centre"), ("eca-perturbed", "ball centre"),
                      ("all", "all constraints"), ("perturb", "inside the sphere")):
        c = next(c for c in evaluate_claims(name, on, off) if key in c.claim)
        assert not c.passed, name
        ok = dict(on, true_min_obstacle_clearance_m=0.001,
                  true_min_obstacle_centre_distance_m=0.101)
        assert next(c for c in evaluate_claims(name, ok, off) if key in c.claim).passed, name

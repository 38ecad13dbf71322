"""Level-set certification (boundary_learn.certify): analytic toys, bounds, labels, the CLI."""

from __future__ import annotations

import itertools
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.certify import (
    ExactLabels,
    certify,
    clopper_pearson_lower,
    clopper_pearson_upper,
    coverage,
    distance_percentiles,
    label_exact,
    sample_level_set,
    write_certification,
)
from boundary_learn.export import load_model, read_model_file, write_model_file
from boundary_learn.export.mlp import MLPWeights
from boundary_learn_cli.main import app

MODELS = Path(__file__).resolve().parent.parent / "models"
runner = CliRunner()


class Disk:
    """Toy model Γ(q) = ‖q − c‖² − 0.8 on the box [−2, 2]² (the 'robot' collides iff ‖q‖ < 1)."""

    lower = np.array([-2.0, -2.0])
    upper = np.array([2.0, 2.0])

    def __init__(self, centre: tuple[float, float] = (0.0, 0.0)) -> None:
        self.c = np.asarray(centre, dtype=np.float64)

    def evaluate(self, q: np.ndarray):
        d = q - self.c
        return (d * d).sum(axis=1) - 0.8, 2.0 * d, None


def unit_disk_truth(q: np.ndarray) -> ExactLabels:
    """Exact labels of the toy: collided iff ‖q‖ < 1; signed distance ‖q‖ − 1."""
    r = np.linalg.norm(q, axis=1)
    return ExactLabels(r < 1.0, r - 1.0)


def test_centred_toy_margin_and_distances():
    # Level set {Γ = L} is the circle of radius √(0.8 + L): inside collision iff L < 0.2.
    c = certify(Disk(), unit_disk_truth, n=1500, n_search=400, seed=3, n_uniform=2000,
                n_near=300, chunk=500)
    assert c.margin is not None and 0.2 - 1e-5 <= c.margin <= 0.2 + 0.02
    assert c.level_set.colliding == c.level_set.n == 1500  # Γ = 0: radius √0.8 < 1
    want = math.sqrt(0.8) - 1.0
    for v in c.level_set.distance_percentiles_m.values():
        assert v == pytest.approx(want, abs=1e-5)
    ms = c.margin_stats
    assert ms is not None and ms.n == 1500 and ms.colliding == 0
    assert ms.colliding_ub95 == pytest.approx(1 - 0.05 ** (1 / 1500))
    assert ms.distance_percentiles_m["p50"] == pytest.approx(math.sqrt(0.8 + c.margin) - 1,
                                                             abs=1e-5)
    # The search log holds failing levels below the margin and the verified one.
    assert any(t["stage"] == "verify" and t["passed"] for t in c.search)
    assert all(not t["passed"] for t in c.search if t["level"] < 0.2 - 1e-5)
    # Independent data: at the margin no collided configuration is predicted free.
    assert c.accuracy["uniform"]["at_margin"]["fnr"] == 0.0
    assert c.accuracy["uniform"]["at_level"]["fnr"] > 0.0
    nb = c.accuracy["near_boundary"]
    assert nb["rows"] == 300 and nb["at_margin"]["false_negatives"] == 0
    json.dumps(c.to_dict())


def test_level_set_crossing_the_boundary():
    # Shifted circle, centre (0.3, 0): at L = 0.2 (radius 1) the arc with cos θ < −0.15 is inside
    # the unit disk (fraction 1 − arccos(−0.15)/π of the arc length); clean iff √(0.8+L) ≥ 1.3.
    c = certify(Disk((0.3, 0.0)), unit_disk_truth, level=0.2, n=3000, n_search=500, seed=5,
                n_uniform=0, n_near=0, chunk=1000)
    frac = 1 - math.acos(-0.15) / math.pi
    assert c.level_set.colliding_fraction == pytest.approx(frac, abs=0.05)
    assert 0 < c.level_set.colliding < c.level_set.n
    assert c.level_set.distance_percentiles_m["p1"] < 0 < c.level_set.distance_percentiles_m["p90"]
    true_margin = 1.3**2 - 0.8
    assert c.margin is not None and true_margin - 1e-5 <= c.margin <= true_margin + 0.04


def test_clopper_pearson_known_values():
    assert clopper_pearson_upper(0, 100_000) == pytest.approx(1 - 0.05 ** 1e-5, rel=1e-9)
    assert clopper_pearson_upper(0, 100_000) == pytest.approx(3e-5, rel=0.01)  # "rule of three"
    # 1 of 10: the bound p solves P(X ≤ 1 | p) = 0.05 (tables: 0.3942).
    p = clopper_pearson_upper(1, 10)
    assert p == pytest.approx(0.3942, abs=1e-4)
    assert (1 - p) ** 10 + 10 * p * (1 - p) ** 9 == pytest.approx(0.05, abs=1e-9)
    assert clopper_pearson_upper(10, 10) == 1.0 and clopper_pearson_upper(0, 0) == 1.0
    assert clopper_pearson_lower(0, 10) == 0.0
    assert clopper_pearson_lower(10, 10) == pytest.approx(0.05 ** 0.1)
    assert clopper_pearson_upper(3, 50) > clopper_pearson_upper(2, 50) > 2 / 50
    with pytest.raises(ValueError):
        clopper_pearson_upper(5, 4)


def test_distance_percentiles():
    d = np.linspace(-1.0, 1.0, 201)
    p = distance_percentiles(np.concatenate([d, [np.nan]]))
    assert p == pytest.approx({"p1": -0.98, "p10": -0.8, "p50": 0.0, "p90": 0.8})
    assert distance_percentiles(np.zeros(0))["p50"] is None


def _random_mlp(seed: int, n: int = 7) -> MLPWeights:
    rng = np.random.default_rng(seed)
    widths = [n, 32, 16, 1]
    ws = tuple(rng.standard_normal((o, i)) / math.sqrt(i) for i, o in itertools.pairwise(widths))
    bs = tuple(0.1 * rng.standard_normal(o) for o in widths[1:])
    return MLPWeights(ws, bs)


class NetModel:
    def __init__(self, net: MLPWeights, lower: np.ndarray, upper: np.ndarray) -> None:
        self.net, self.lower, self.upper = net, lower, upper


@pytest.mark.parametrize("spread", [False, True])
def test_level_set_points_on_the_set_and_inside_limits(spread):
    lo = np.array([-2.9, -1.76, -2.9, -3.07, -2.9, -0.02, -2.9])
    hi = np.array([2.9, 1.76, 2.9, -0.07, 2.9, 3.75, 2.9])
    m = NetModel(_random_mlp(1), lo, hi)
    s = sample_level_set(m, lo, hi, 0.0, 800, 7, spread=spread, tol=1e-7)
    assert len(s) == 800 and s.spread.sum() == (240 if spread else 0)
    assert np.all(np.abs(s.residual) <= 1e-7)
    assert np.all(s.q >= lo) and np.all(s.q <= hi)
    # value is Γ at q in float64 (not the float32 coarse phase)
    from boundary_learn.export.mlp import mlp_value

    np.testing.assert_allclose(mlp_value(m.net, s.q)[:, 0], s.value, atol=1e-12)
    assert 0 < s.converged_fraction <= 1 and s.n_seeds >= 800 - s.spread.sum()
    # deterministic in the seed
    s2 = sample_level_set(m, lo, hi, 0.0, 800, 7, spread=spread, tol=1e-7)
    np.testing.assert_array_equal(s.q, s2.q)


def test_generic_evaluator_and_limits_clip_the_set():
    # Circle of radius 1.2 in the box [−1, 1]²: only the arcs near the corners are inside.
    class Circle:
        def evaluate(self, q):
            return (q * q).sum(axis=1) - 1.44, 2 * q, None

    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    s = sample_level_set(Circle(), lo, hi, 0.0, 400, 0, tol=1e-9)
    assert len(s) == 400
    np.testing.assert_allclose(np.linalg.norm(s.q, axis=1), 1.2, atol=1e-9)
    assert np.all(np.abs(s.q) <= 1.0)
    # an unreachable level (above max Γ in the box) gives no points, not a wrong sample
    empty = sample_level_set(Circle(), lo, hi, 5.0, 50, 0, max_seeds=500)
    assert len(empty) == 0 and empty.n_converged == 0


def test_spreading_increases_coverage():
    # All seeds clustered near angle 0 of the circle: projection alone stays there; tangent
    # walks spread the sample around the circle.
    rng = np.random.default_rng(0)
    seeds = np.array([0.95, 0.0]) + 0.01 * rng.standard_normal((64, 2))
    m = Disk()

    def angular_bins(q):
        a = np.arctan2(q[:, 1], q[:, 0])
        return len(np.unique(np.floor((a + np.pi) / (2 * np.pi) * 36)))

    kw = {"seeds": seeds, "walk_steps": 30, "spread_fraction": 0.5}
    plain = sample_level_set(m, m.lower, m.upper, 0.2, 600, 1, spread=False, **kw)
    spread = sample_level_set(m, m.lower, m.upper, 0.2, 600, 1, spread=True, **kw)
    assert angular_bins(spread.q) >= 2 * angular_bins(plain.q) + 2
    assert (spread.coverage["per_joint_std"][1] > 2 * plain.coverage["per_joint_std"][1])
    np.testing.assert_allclose(np.linalg.norm(spread.q, axis=1), 1.0, atol=1e-6)


def test_coverage_of_uniform_points():
    rng = np.random.default_rng(2)
    q = rng.random((20000, 3))
    c = coverage(q, np.zeros(3), np.ones(3))
    assert c["per_joint_std"] == pytest.approx([1 / math.sqrt(12)] * 3, abs=0.01)
    assert c["per_joint_bins_occupied"] == [1.0, 1.0, 1.0] and c["occupied_cells"] == 64


def test_exact_labels_batch_equals_loop(panda):
    m = load_model(MODELS / "panda_sca_paper_arch.npz", robot=panda)
    s = sample_level_set(m, m.lower, m.upper, 0.0, 24, 11)
    rng = np.random.default_rng(4)
    q = np.concatenate([s.q, panda.sample_uniform(rng, 8)])
    batch = label_exact(panda, q)
    assert batch.collided.any() and (~batch.collided).any()
    for k in range(len(q)):
        one = label_exact(panda, q[k])
        assert one.collided[0] == batch.collided[k]
        assert one.distance[0] == pytest.approx(batch.distance[k], abs=1e-12)
    # collided (mesh) agrees with a negative convex distance on these points up to a few mm
    assert np.all((batch.distance < -0.005) <= batch.collided)


def test_exact_labels_two_workers(panda):
    from boundary_learn.certify import ExactLabeler

    q = panda.sample_uniform(np.random.default_rng(9), 600)
    one = ExactLabeler(panda)(q)
    two = ExactLabeler(panda, workers=2, chunk=200)(q)
    np.testing.assert_array_equal(one.collided, two.collided)
    np.testing.assert_allclose(one.distance, two.distance, atol=1e-12)


def _run(*args: str):
    return runner.invoke(app, list(args), env={"COLUMNS": "150"})


def _one_line_error(r, needle: str) -> None:
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.output
    assert needle in lines[0] and "Traceback" not in r.output


def test_cli_certify_small_panda_run_and_write(tmp_path):
    model = tmp_path / "sca.npz"
    shutil.copy(MODELS / "panda_sca_paper_arch.npz", model)
    r = _run("certify", str(model), "--n", "300", "--n-search", "150", "--n-uniform", "1000",
             "--n-near", "100", "--seed", "2", "--json", "--write")
    # it carries a certification over 100 000 points: replacing it needs --force (issue 21)
    _one_line_error(r, "already carries a certification over 100000")
    r = _run("certify", str(model), "--n", "300", "--n-search", "150", "--n-uniform", "1000",
             "--n-near", "100", "--seed", "2", "--json", "--write", "--force")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    ls = d["level_set"]
    assert ls["n"] == 300 and 0 < ls["colliding"] < 300  # Γ = 0 crosses the true boundary
    assert ls["colliding_ub95"] >= ls["colliding"] / 300
    assert set(ls["distance_percentiles_m"]) == {"p1", "p10", "p50", "p90"}
    assert d["margin"] is not None and d["margin"] > 0
    assert d["margin_stats"]["colliding"] == 0 and d["margin_stats"]["n"] == 300
    meta, _ = read_model_file(model)
    assert meta["certification"]["margin"] == d["margin"]
    assert load_model(model, robot=None).margin == pytest.approx(d["margin"])
    from boundary_learn.export.card import model_card

    card = model_card(model)
    assert "Certification" in card and f"{d['margin']:.4g}" in card


def test_write_certification_refuses_changed_weights(tmp_path):
    model = tmp_path / "sca.npz"
    shutil.copy(MODELS / "panda_sca_paper_arch.npz", model)
    meta, arrays = read_model_file(model)
    from boundary_learn.certify import model_digest
    from boundary_learn.export import ModelFileError

    cert = {"margin": 1.0, "model": {"arrays_sha256": model_digest(meta)}}
    write_certification(model, cert)
    assert load_model(model).margin == 1.0
    arrays["W0"] = arrays["W0"] + 1e-3
    changed = tmp_path / "changed.npz"
    write_model_file(changed, arrays, {k: v for k, v in meta.items() if k != "array_sha256"})
    changed.replace(model)
    with pytest.raises(ModelFileError, match="changed"):
        write_certification(model, cert)
    assert not list(tmp_path.glob(".*certify*"))


def test_cli_certify_user_errors(tmp_path):
    src = MODELS / "panda_sca_paper_arch.npz"
    _one_line_error(_run("certify", str(src), "--level", "nan"), "--level")
    _one_line_error(_run("certify", str(src), "--n", "0"), "--n")
    _one_line_error(_run("certify", str(src), "--n", "-5"), "--n")
    _one_line_error(_run("certify", str(tmp_path / "missing.npz")), "not found")
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(b"not a model")
    _one_line_error(_run("certify", str(bad), "--n", "10"), "corrupt.npz")
    # a model of another robot (same layout, other URDF hash)
    meta, arrays = read_model_file(src)
    meta["robot"]["urdf_sha256"] = "0" * 64
    other = tmp_path / "other_robot.npz"
    write_model_file(other, arrays, {k: v for k, v in meta.items() if k != "array_sha256"})
    _one_line_error(_run("certify", str(other), "--n", "10"), "trained for robot")
    _one_line_error(_run("certify", str(src), "--n", "10", "--robot", "ur5"), "trained for")
    # a JSDF model is certified (boundary_learn.certify.jsdf); SCA-only options are refused
    _one_line_error(_run("certify", str(MODELS / "panda_jsdf_compact.npz"), "--n", "10",
                         "--level", "0.5"), "--level applies only to self-collision (SCA)")


def test_certify_imports_no_torch():
    import subprocess
    import sys

    code = ("import sys, boundary_learn.certify, boundary_learn_cli.commands.certify; "
            "print('torch' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "False"


def test_failed_verification_is_refined_with_full_n():
    # Rare collisions: a thin sliver of the level set collides for levels below 0.5 (points
    # with q₀/‖q‖ > 0.99995, 0.3 % of the circle). The 50-point bisection misses it, the N-point
    # verification finds it, and ε* must still end within the resolution of the true margin.
    class Toy(Disk):
        pass

    def truth(q):
        r = np.linalg.norm(q, axis=1)
        lev = (q * q).sum(axis=1) - 0.8
        col = (lev < 0.5) & (q[:, 0] / np.maximum(r, 1e-12) > 0.99995)
        return ExactLabels(col, np.where(col, -0.01, 0.01))

    c = certify(Toy(), truth, level=0.0, other_levels=[0.3], n=4000, n_search=50, seed=1,
                n_uniform=0, n_near=0, chunk=1000, resolution=0.02)
    stages = [t["stage"] for t in c.search]
    assert c.margin is not None and 0.5 - 1e-6 <= c.margin <= 0.5 + 0.021, c.search
    assert "verify" in stages and "verify-bisect" in stages
    assert any(t["stage"] == "verify" and not t["passed"] for t in c.search)
    assert c.margin_stats is not None and c.margin_stats.n == 4000
    assert c.margin_stats.colliding == 0
    assert c.margin_stats.distance_percentiles_m["p50"] == pytest.approx(0.01)

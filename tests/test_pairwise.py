"""The pairwise SCA form: relative-pose kinematics, heads, smooth minimum, per-pair certification.

Derivatives are checked against torch autograd (float64, pytorch-kinematics FK — an independent
implementation of the kinematics) and central finite differences; certification against a toy
whose boundary is known exactly; the whole path through the CLI with CliRunner.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from boundary_learn import load_model
from boundary_learn.certify.pairwise import certify_pairs, write_pair_margins
from boundary_learn.export.pair_kinematics import PairKinematics
from boundary_learn.export.pairwise import smooth_min
from boundary_learn.sampling.pair_data import PairData, generate_pair_data
from boundary_learn.training.pairwise import PairwiseConfig, train_pairwise
from boundary_learn_cli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def tiny(panda, tmp_path_factory):
    """A pairwise Panda model trained for a few steps on a small seeded data set."""
    d = tmp_path_factory.mktemp("pairwise")
    data = generate_pair_data(panda, n_uniform=3000, n_focused=300, seed=0, workers=1)
    test = generate_pair_data(panda, n_uniform=1500, n_focused=200, seed=1, workers=1)
    model, rec = train_pairwise(data, panda, d / "pw.npz",
                                PairwiseConfig(hidden=(16, 16), steps=60, batch=256, seed=0))
    return {"dir": d, "data": data, "test": test, "model": model, "record": rec,
            "path": d / "pw.npz"}


def _pairs(panda):
    t = panda.tree
    return [(t.link_index(a), t.link_index(b)) for a, b in panda.allowed_pairs]


def test_pair_kinematics_derivatives_match_finite_differences(panda):
    pk = PairKinematics(panda.tree, _pairs(panda), panda.n_joints)
    rng = np.random.default_rng(0)
    q = panda.sample_uniform(rng, 3)
    f, jq, hq = pk.hessian(q)
    e = 1e-6
    eye = np.eye(panda.n_joints)
    jfd = np.stack([(pk.features(q + e * eye[k]) - pk.features(q - e * eye[k])) / (2 * e)
                    for k in range(panda.n_joints)], -1)
    assert np.abs(jq - jfd).max() < 1e-8
    hfd = np.stack([(pk.jacobian(q + e * eye[k])[1] - pk.jacobian(q - e * eye[k])[1]) / (2 * e)
                    for k in range(panda.n_joints)], -1)
    assert np.abs(hq - hfd).max() < 1e-7
    dq = rng.normal(size=panda.n_joints)
    f1, _j1, fd, fdd = pk.directional(q[0], dq)
    np.testing.assert_allclose(f1, f[0], atol=1e-14)
    np.testing.assert_allclose(fd, jq[0] @ dq, atol=1e-12)
    np.testing.assert_allclose(fdd, np.einsum("pfnm,n,m->pf", hq[0], dq, dq), atol=1e-11)


def test_relative_pose_matches_pytorch_kinematics(panda):
    pk = PairKinematics(panda.tree, _pairs(panda), panda.n_joints)
    q = panda.sample_uniform(np.random.default_rng(1), 4)
    tw = panda.fk_torch(torch.tensor(q, dtype=torch.float64)).numpy()
    li = {n: i for i, n in enumerate(panda.collision_links)}
    ref = np.stack([np.linalg.inv(tw[:, li[a]]) @ tw[:, li[b]]
                    for a, b in panda.allowed_pairs], axis=1)[..., :3, :]
    # pytorch-kinematics parses the URDF constants in float32 (see test_robot)
    np.testing.assert_allclose(pk.features(q), ref.reshape(4, -1, 12), atol=1e-6)


def test_head_gradient_is_zero_outside_its_chain(tiny, panda):
    m = tiny["model"]
    q = panda.sample_uniform(np.random.default_rng(2), 5)
    _, g = m.pair_value_and_gradient(q)
    for p in range(m.n_pairs):
        outside = [j for j in range(panda.n_joints) if j not in m.kin.chain_q[p]]
        assert np.all(g[:, p, outside] == 0.0)
    # finger–link5 moves with joints 6 and 7 only
    k = m.pair_links.index(("panda_leftfinger", "panda_link5"))
    assert m.kin.chain_q[k] == [5, 6]


def test_smooth_min_bound_holds_on_random_inputs():
    rng = np.random.default_rng(3)
    for tau in (1e-3, 0.01, 0.1):
        x = rng.normal(scale=0.1, size=(2000, 17))
        s, w = smooth_min(x, tau)
        mn = x.min(axis=1)
        assert np.all(s <= mn + 1e-15)
        assert np.all(s >= mn - tau * np.log(17) - 1e-12)
        np.testing.assert_allclose(w.sum(axis=1), 1.0)


def _torch_gamma(m, panda):
    """Γ(q) of a pairwise model rebuilt in torch (the tree's FK in torch, autograd)."""
    from boundary_learn.training.torch_fk import torch_forward

    tree = panda.tree
    margins = torch.tensor(m.pair_margin)

    def gamma(q: torch.Tensor) -> torch.Tensor:
        t = torch_forward(tree, q[None], list(range(tree.n_links)))[0]
        vals = []
        for p, (a, b) in enumerate(m.pair_links):
            ia, ib = tree.link_index(a), tree.link_index(b)
            f = (torch.linalg.inv(t[ia]) @ t[ib])[:3, :].reshape(12)
            x = f
            net = m.heads[p]
            for k, (w, bb) in enumerate(zip(net.weights, net.biases, strict=True)):
                x = torch.tensor(w) @ x + torch.tensor(bb)
                if k < len(net.weights) - 1:
                    x = torch.tanh(x)
            vals.append(x[0])
        v = torch.stack(vals) - margins
        return -m.tau * torch.logsumexp(-v / m.tau, dim=0)

    return gamma


def test_value_gradient_hessian_match_autograd_float64(tiny, panda):
    m = tiny["model"]
    gamma = _torch_gamma(m, panda)
    rng = np.random.default_rng(4)
    for q in panda.sample_uniform(rng, 3):
        qt = torch.tensor(q, dtype=torch.float64, requires_grad=True)
        v_t = gamma(qt)
        (g_t,) = torch.autograd.grad(v_t, qt)
        h_t = torch.autograd.functional.hessian(gamma, qt)
        v, g, h = m.evaluate(q)
        assert abs(v - float(v_t.detach())) < 1e-12
        np.testing.assert_allclose(g, g_t.numpy(), atol=1e-10)
        np.testing.assert_allclose(h, h_t.numpy(), atol=1e-8)
        dq = rng.normal(size=panda.n_joints)
        v1, g1, c1 = m.evaluate_directional(q, dq)
        assert abs(v1 - v) < 1e-12
        np.testing.assert_allclose(g1, g, atol=1e-12)
        assert abs(c1 - dq @ h @ dq) < 1e-8 * max(1.0, abs(c1))


def test_batched_equals_single(tiny, panda):
    m = tiny["model"]
    q = panda.sample_uniform(np.random.default_rng(5), 6)
    v, g = m.value_and_gradient(q)
    vb, gb, _hb = m.evaluate(q)
    np.testing.assert_allclose(v, vb, atol=1e-13)
    np.testing.assert_allclose(g, gb, atol=1e-12)
    for k in range(len(q)):
        assert abs(m.value(q[k]) - v[k]) < 1e-13
        np.testing.assert_allclose(m.gradient(q[k]), g[k], atol=1e-12)


def test_model_file_roundtrip_records_pairs_and_identity(tiny, panda):
    m = load_model(tiny["path"], robot=panda)
    assert m.kind == "sca" and m.form == "pairwise" and m.units == "m"
    assert m.pair_links == list(panda.allowed_pairs)
    assert m.meta["robot"]["urdf_sha256"] == panda.urdf_sha256
    assert m.joint_names == list(panda.joint_names)
    assert len(m.meta["training"]["pairs"]) == m.n_pairs


def test_certification_finds_a_known_margin(tiny, panda):
    """Toy: the 'true' distance of pair p is its own head minus b_p, so the pair collides exactly
    where ĥ_p ≤ b_p: the certified margin must land in [b_p, b_p + step]."""
    m = tiny["model"]
    data = tiny["test"]
    # b_p inside the range of ĥ_p on the data, so every pair has colliding rows
    b = np.quantile(m.pair_distances(data.uniform_q), 0.05, axis=0)
    evs = {}

    def toy_distance(q: np.ndarray, p: int) -> np.ndarray:
        from boundary_learn.certify.pairwise import PairEvaluator

        ev = evs.setdefault(p, PairEvaluator(m, p))
        return ev.value(q) - b[p]

    # toy data: the rows labelled with the toy distance
    qs = data.uniform_q
    ud = np.stack([toy_distance(qs, p) for p in range(m.n_pairs)], axis=1)
    fd = np.array([toy_distance(data.focused_q[k:k + 1], int(data.focused_pair[k]))[0]
                   for k in range(0, len(data.focused_q))])
    toy = PairData(data.pairs, qs, ud, data.focused_q, fd, data.focused_pair, data.manifest)
    rec = certify_pairs(m, panda, toy, n_level=300, step_m=0.002, seed=0,
                        pair_distance=toy_distance)
    eps = np.asarray(rec["pair_margin_m"])
    assert np.all(eps >= b) and np.all(eps <= b + 0.002 + 1e-3)
    assert rec["certified"]
    for r in rec["pairs"]:
        assert r["level_colliding"] == 0 and r["false_accepts_rows"] == 0


def test_certified_margins_written_and_used(tiny, panda, tmp_path):
    m = tiny["model"]
    rec = certify_pairs(m, panda, tiny["test"], n_level=200, seed=0, max_rounds=3)
    out = write_pair_margins(tiny["path"], tmp_path / "cert.npz", rec)
    mc = load_model(out, robot=panda)
    np.testing.assert_allclose(mc.pair_margin, rec["pair_margin_m"])
    assert mc.meta["certification_pairs"]["n_level"] == 200
    q = panda.sample_uniform(np.random.default_rng(6), 50)
    x = m.pair_distances(q) - mc.pair_margin
    np.testing.assert_allclose(mc.value(q), smooth_min(x, mc.tau)[0], atol=1e-13)


def test_controller_steps_with_a_pairwise_model(tiny, panda):
    from boundary_learn.control.ds import LinearDS
    from boundary_learn.control.factory import controller_for
    from boundary_learn.control.interfaces import SCAEvaluator

    m = tiny["model"]
    assert isinstance(m, SCAEvaluator)
    dyn, qp = controller_for("panda", LinearDS(np.array([0.4, -0.2, 0.4]), 5.0), robot=panda,
                             sca=m)
    q = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])
    dq = np.zeros(7)
    for _ in range(50):
        tau, diag = qp.step(dyn.compute(q, dq))
        assert np.isfinite(tau).all() and diag.fallback_level < 2
        dq = dq + 1e-3 * dyn.forward_dynamics(q, dq, tau)
        q = q + 1e-3 * dq


def _run(*args: str):
    return runner.invoke(app, list(args), env={"COLUMNS": "150"})


def test_cli_sample_train_certify(tmp_path):
    d = tmp_path / "d.npz"
    r = _run("sample", "pairs", "--out", str(d), "--n-uniform", "1500", "--n-focused", "100",
             "--workers", "1")
    assert r.exit_code == 0, r.output
    t = tmp_path / "t.npz"
    r = _run("sample", "pairs", "--out", str(t), "--n-uniform", "800", "--n-focused", "100",
             "--workers", "1", "--seed", "1")
    assert r.exit_code == 0, r.output
    mo = tmp_path / "m.npz"
    r = _run("train", "sca-pairwise", "--data", str(d), "--out", str(mo), "--arch", "8,8",
             "--steps", "20", "--batch", "64")
    assert r.exit_code == 0, r.output
    # certification on the training seed is refused
    r = _run("certify-pairs", str(mo), "--data", str(d), "--out", str(tmp_path / "c.npz"))
    assert r.exit_code != 0 and "fresh" in r.output and "Traceback" not in r.output
    r = _run("certify-pairs", str(mo), "--data", str(t), "--out", str(tmp_path / "c.npz"),
             "--n-level", "100")
    assert r.exit_code == 0, r.output
    assert load_model(tmp_path / "c.npz").meta["certification_pairs"]["n_level"] == 100
    # an existing output is not overwritten without --force
    before = (tmp_path / "c.npz").read_bytes()
    r = _run("certify-pairs", str(mo), "--data", str(t), "--out", str(tmp_path / "c.npz"))
    assert r.exit_code != 0 and "Traceback" not in r.output
    assert (tmp_path / "c.npz").read_bytes() == before


def test_cli_bad_inputs(tmp_path):
    r = _run("sample", "pairs", "--out", str(tmp_path / "x.txt"))
    assert r.exit_code != 0 and ".npz" in r.output and "Traceback" not in r.output
    r = _run("train", "sca-pairwise", "--data", str(tmp_path / "missing.npz"),
             "--out", str(tmp_path / "m.npz"))
    assert r.exit_code != 0 and "not found" in r.output and "Traceback" not in r.output
    r = _run("certify-pairs", "panda_sca", "--data", str(tmp_path / "x.npz"),
             "--out", str(tmp_path / "c.npz"))
    assert r.exit_code != 0 and "not a pairwise" in r.output and "Traceback" not in r.output


def test_subset_pairs_keeps_each_pairs_own_rows(tiny):
    from boundary_learn.training.pairwise import subset_pairs

    d = tiny["data"]
    pick = [d.pairs[5], d.pairs[2]]
    s = subset_pairs(d, pick)
    for i, p in enumerate((5, 2)):
        a, b = s.rows(i), d.rows(p)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_pair_data_is_a_deterministic_function_of_its_seed(panda):
    a = generate_pair_data(panda, n_uniform=300, n_focused=20, seed=3, workers=1)
    b = generate_pair_data(panda, n_uniform=300, n_focused=20, seed=3, workers=2, chunk=100)
    assert a.array_digests() == b.array_digests()


def test_pair_data_card_regenerates_its_sample(panda):
    """datasets/panda_pairs_test: the first uniform rows of the card's seed, labelled again."""
    import json
    from pathlib import Path

    from boundary_learn.sampling.labeler import SelfCollisionLabeler
    from boundary_learn.sampling.pair_data import label_pairs

    card = Path(__file__).resolve().parent.parent / "datasets" / "panda_pairs_test"
    man = json.loads((card / "manifest.json").read_text())
    assert man["robot"]["urdf_sha256"] == panda.urdf_sha256
    q_s = np.load(card / "sample_uniform_q.npy", allow_pickle=False)
    d_s = np.load(card / "sample_uniform_d.npy", allow_pickle=False)
    rng = np.random.default_rng(np.random.SeedSequence([man["seed"], 31]))
    q = panda.sample_uniform(rng, len(q_s))
    np.testing.assert_array_equal(q, q_s)
    pairs = [tuple(p) for p in man["pairs"]]
    d = label_pairs(SelfCollisionLabeler(panda, "convex", pairs=pairs), q[:100])
    np.testing.assert_allclose(d, d_s[:100], atol=1e-3)  # GJK iterates (see test_dataset_cards)


@pytest.fixture(scope="module")
def composed(panda, tmp_path_factory):
    """The composed-SDF form from the bundled compact JSDF, 8 surface points per pair."""
    from boundary_learn.robot.never_pairs import possibly_colliding_pairs
    from boundary_learn.training.pairwise_sdf import compose_pairwise_sdf

    out = tmp_path_factory.mktemp("composed") / "c.npz"
    compose_pairwise_sdf(panda, load_model("panda_jsdf_compact"), out,
                         pairs=possibly_colliding_pairs(panda), k_points=8)
    return load_model(out, robot=panda)


def test_composed_sdf_derivatives(composed, panda):
    m = composed
    assert m.form == "pairwise_sdf" and m.n_points == 8
    rng = np.random.default_rng(8)
    q = panda.sample_uniform(rng, 3)
    v, g, h = m.evaluate(q)
    e = 1e-6
    eye = np.eye(panda.n_joints)
    gfd = np.stack([(m.value(q + e * eye[k]) - m.value(q - e * eye[k])) / (2 * e)
                    for k in range(panda.n_joints)], -1)
    np.testing.assert_allclose(g, gfd, atol=1e-7)
    hfd = np.stack([(m.gradient(q + e * eye[k]) - m.gradient(q - e * eye[k])) / (2 * e)
                    for k in range(panda.n_joints)], -1)
    np.testing.assert_allclose(h, hfd, atol=1e-5 * max(1.0, np.abs(h).max()))
    vg, gg = m.value_and_gradient(q)
    np.testing.assert_allclose(vg, v, atol=1e-12)
    np.testing.assert_allclose(gg, g, atol=1e-10)
    for k in range(len(q)):
        dq = rng.normal(size=panda.n_joints)
        a, b, c = m.evaluate_directional(q[k], dq)
        assert abs(a - v[k]) < 1e-12
        np.testing.assert_allclose(b, g[k], atol=1e-10)
        assert abs(c - dq @ h[k] @ dq) < 1e-7 * max(1.0, abs(c))


def test_composed_sdf_culling_changes_nothing_measurable(composed, panda):
    from boundary_learn.export.pairwise import smooth_min

    m = composed
    q = panda.sample_uniform(np.random.default_rng(9), 300)
    f = m.kin.features(q)
    full = smooth_min((m._sdf_values(m._x(f)) - m.pair_margin[None, :, None])
                      .reshape(len(q), -1), m.tau)[0]
    np.testing.assert_allclose(m.value(q), full, atol=1e-9)
    assert m._active(f).sum() < f.shape[0] * f.shape[1]  # something is culled


# ---------------------------------------------------------------------- the shipped models
def test_shipped_pairwise_models_are_certified_and_exclude_never_pairs(panda):
    from boundary_learn.robot.model import RobotModel
    from boundary_learn.robot.never_pairs import possibly_colliding_pairs

    for name, robot in (("panda_sca_pairwise", panda), ("ur5_sca_pairwise", None)):
        robot = robot or RobotModel.from_preset("ur5")
        m = load_model(name, robot=robot)
        assert m.form == "pairwise" and 0.0 <= m.margin < 0.005
        cert = m.meta["certification_pairs"]
        assert cert["certified"] and all(r["level_colliding"] == 0 for r in cert["pairs"])
        assert np.allclose(m.pair_margin, cert["pair_margin_m"])
        assert m.pair_links == possibly_colliding_pairs(robot)


def _sim(tmp_path, duration: str):
    r = _run("simulate", "--scenario", "sca-jl", "--sca-form", "pairwise", "--duration",
             duration, "--no-plots", "--out", str(tmp_path / "o"))
    assert r.exit_code == 0, r.output
    import json

    return json.loads((tmp_path / "o" / "metrics.json").read_text())


def test_simulate_with_the_pairwise_form(tmp_path):
    m = _sim(tmp_path, "0.3")
    assert list(m["model_files"]) == ["sca_pairwise"]
    assert m["true_self_collision_steps"] == 0 and m["qp_fallback_steps"] == 0


@pytest.mark.slow
def test_sca_jl_full_duration_with_the_pairwise_form(tmp_path):
    """The arm is driven into its own body: it never collides, never falls back, and stops
    within a few cm of contact (exact geometry)."""
    m = _sim(tmp_path, "10")
    assert m["true_self_collision_steps"] == 0 and m["qp_fallback_steps"] == 0
    assert 0.0 < m["true_min_self_distance_m"] < 0.04
    assert all(v == 0 for v in m["hard_violation_steps"].values())

"""Active refinement, the conservative distance loss and the SVM baseline (seeded, small)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from boundary_learn import load_dataset, load_model
from boundary_learn.certify import label_exact
from boundary_learn.export.modelfile import read_model_file, write_model_file
from boundary_learn.export.svm import SVMBoundary, load_svm
from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
from boundary_learn.training.loop import LoopConfig
from boundary_learn.training.refine import RefineConfig, refine
from boundary_learn.training.sca import (
    SCATrainConfig,
    conservative_huber,
    tanh_mlp_from_weights,
    train_sca,
)
from boundary_learn.training.svm import SVMTrainConfig, fit_svm, sklearn_scores
from boundary_learn_cli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def small(panda, tmp_path_factory):
    """A small Panda problem: boundary training data, an independent near-boundary set, and a
    deliberately bad model (tiny net, two epochs)."""
    root = tmp_path_factory.mktemp("refine")
    sample_self_collision(panda, SelfCollisionSamplerConfig(
        n=4000, strategy="boundary", shard_size=2000, seed=20), root / "train")
    sample_self_collision(panda, SelfCollisionSamplerConfig(
        n=3000, strategy="boundary", shard_size=3000, seed=21), root / "near")
    cfg = SCATrainConfig(form="classification", hidden=(32, 32), loop=LoopConfig(
        epochs=2, batch_size=512, lr=3e-3, patience=5, seed=0, device="cpu"))
    train_sca(root / "train", root / "bad.npz", cfg)
    return root


def _near_accuracy(model, root) -> float:
    nb = load_dataset(root / "near")
    d = np.asarray(nb.min_distance)
    sel = np.abs(d) <= 0.03
    return float(((model.value(np.asarray(nb.q)[sel]) > 0) == ~np.asarray(nb.collided)[sel])
                 .mean())


def _cfg(**kw) -> RefineConfig:
    base = dict(rounds=2, per_round=1500, certify_n=300, epochs_per_round=8,
                minutes_per_round=None, lr=3e-3, batch_size=512, replay_rows=4000,
                new_repeat=2, seed=3)
    base.update(kw)
    return RefineConfig(**base)


def test_refine_improves_a_bad_model_and_resumes(small, tmp_path, panda):
    out = tmp_path / "refined.npz"
    res = refine(small / "bad.npz", small / "train", out, _cfg(), robot=panda)
    bad = load_model(small / "bad.npz", robot=panda)
    good = load_model(out, robot=panda)
    # Measured with exact labels (not by the model itself): the zero level set of the refined
    # model lies much closer to the true boundary (median |true distance| on fresh seeds).
    from boundary_learn.certify import sample_level_set

    def zero_level_median_abs_distance(m, seed):
        s = sample_level_set(m, m.lower, m.upper, 0.0, 400, seed)
        return float(np.median(np.abs(label_exact(panda, s.q).distance)))

    d0, d1 = (zero_level_median_abs_distance(m, 99) for m in (bad, good))
    assert d1 < 0.8 * d0, (d0, d1)
    # ... and it classifies independent near-boundary data no worse (exact labels).
    assert _near_accuracy(good, small) > _near_accuracy(bad, small) - 0.03
    # Per-round record in the model file and next to it.
    meta, _ = read_model_file(out)
    rounds = meta["refinement"]["rounds"]
    assert [r["round"] for r in rounds] == [0, 1, 2]
    for r in rounds:
        assert r["level_sets"]["zero"]["n"] > 0 and np.isfinite(r["margin"])
    side = json.loads(out.with_name("refined.refine.json").read_text())
    assert side["rounds"][-1]["margin"] == rounds[-1]["margin"]
    # The appended dataset is a valid, complete, checksummed dataset of this robot.
    ds = load_dataset(res["dataset"], robot=panda)
    assert ds.manifest["complete"] and len(ds.manifest["shards"]) == 2 and len(ds) == 3000
    lab = label_exact(panda, np.asarray(ds.q)[:50])
    assert np.array_equal(lab.collided, np.asarray(ds.collided)[:50])
    # The user's dataset is untouched.
    assert load_dataset(small / "train").manifest["n_shards"] == 2
    # Re-run: finished rounds are skipped (same shards, same model, nothing re-sampled).
    shard_bytes = {p.name: p.read_bytes() for p in sorted(ds.path.glob("shard-*.npy"))}
    w1 = np.load(out)["W0"].copy()
    refine(small / "bad.npz", small / "train", out, _cfg(), robot=panda, force=True)
    assert {p.name: p.read_bytes() for p in sorted(ds.path.glob("shard-*.npy"))} == shard_bytes
    np.testing.assert_array_equal(np.load(out)["W0"], w1)


def test_refine_resumes_after_an_interrupted_round(small, tmp_path, panda):
    out = tmp_path / "r.npz"
    refine(small / "bad.npz", small / "train", out, _cfg(rounds=1), robot=panda)
    work = tmp_path / "r.refine"
    w_before = np.load(work / "round-00.npz")["W1"].copy()
    # Simulate a crash after round 0's shard and fine-tune checkpoint were written, before its
    # model file and the final measurement: the re-run rebuilds them from what is on disk.
    (work / "round-00.npz").unlink()
    (work / "round-01.json").unlink()
    shard = (tmp_path / "r.refine-data" / "shard-00000.npy").read_bytes()
    refine(small / "bad.npz", small / "train", out, _cfg(rounds=1), robot=panda, force=True)
    np.testing.assert_array_equal(np.load(work / "round-00.npz")["W1"], w_before)
    assert (tmp_path / "r.refine-data" / "shard-00000.npy").read_bytes() == shard
    assert load_dataset(tmp_path / "r.refine-data").manifest["complete"]


def test_conservative_loss_penalises_overestimation():
    target = torch.linspace(-0.5, 0.5, 101)
    over, under = conservative_huber(target + 0.05, target, 5.0), \
        conservative_huber(target - 0.05, target, 5.0)
    assert float(over) == pytest.approx(5.0 * float(under), rel=1e-5)
    assert float(over) > float(under)
    # w = 1 is the symmetric Huber loss of the previous trainer.
    pred = target + torch.randn(101, generator=torch.Generator().manual_seed(0)) * 0.3
    ref = torch.nn.HuberLoss(delta=0.1)(pred, target)
    assert float(conservative_huber(pred, target, 1.0)) == pytest.approx(float(ref), rel=1e-6)
    # The minimiser of the expected loss moves toward under-estimation (here: constant fit).
    y = torch.randn(4000, generator=torch.Generator().manual_seed(1)) * 0.2
    c = torch.zeros(1, requires_grad=True)
    opt = torch.optim.Adam([c], lr=0.01)
    for _ in range(800):
        opt.zero_grad()
        conservative_huber(c.expand_as(y), y, 8.0).backward()
        opt.step()
    assert float(c.detach()) < float(y.median()) - 0.05


def test_conservative_loss_config_is_checked():
    from boundary_learn.errors import ConfigError

    with pytest.raises(ConfigError, match="distance form"):
        SCATrainConfig(form="classification", overestimate_weight=3.0).validate()
    with pytest.raises(ConfigError, match=">= 1"):
        SCATrainConfig(form="distance", overestimate_weight=0.5).validate()
    assert "overestimate_weight" not in SCATrainConfig().to_dict()  # old configs stay valid
    assert SCATrainConfig(form="distance", overestimate_weight=4.0).to_dict()[
        "overestimate_weight"] == 4.0


def test_fine_tune_starts_from_the_exported_weights(small, panda):
    m = load_model(small / "bad.npz", robot=panda)
    net = tanh_mlp_from_weights(m.net, m.lower, m.upper, 1.0)
    q = panda.sample_uniform(np.random.default_rng(0), 200)
    with torch.no_grad():
        got = net(torch.tensor(q, dtype=torch.float32))[:, 0].double().numpy()
    np.testing.assert_allclose(got, m.value(q), atol=1e-4)


def _svm(seed: int = 0) -> SVMBoundary:
    rng = np.random.default_rng(seed)
    lower, upper = -np.ones(3) * 2.0, np.ones(3) * 1.5
    meta = {"kind": "sca_svm", "robot": {"name": "toy", "urdf_sha256": "0" * 64,
                                          "joint_names": ["a", "b", "c"],
                                          "lower": lower.tolist(), "upper": upper.tolist()}}
    return SVMBoundary(meta, rng.uniform(-1, 1, (40, 3)), rng.normal(size=40), 0.3, 1.7,
                       0.5 * (lower + upper), 0.5 * (upper - lower))


def test_svm_gradient_hessian_and_directional_equal_finite_differences():
    m = _svm()
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.5, 1.2, (5, 3))
    v, g, h = m.evaluate(q)
    np.testing.assert_allclose(v, m.value(q), rtol=1e-12)
    _, g2 = m.value_and_gradient(q)
    np.testing.assert_allclose(g2, g, rtol=1e-10, atol=1e-12)
    eps = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        fd = (m.value(q + e) - m.value(q - e)) / (2 * eps)
        np.testing.assert_allclose(g[:, i], fd, rtol=1e-6, atol=1e-7)
        fdg = (m.gradient(q + e) - m.gradient(q - e)) / (2 * eps)
        np.testing.assert_allclose(h[:, :, i], fdg, rtol=1e-5, atol=1e-6)
    dq = rng.normal(size=3)
    val, grad, curv = m.evaluate_directional(q[0], dq)
    assert val == pytest.approx(v[0], rel=1e-12)
    np.testing.assert_allclose(grad, g[0], rtol=1e-10)
    assert curv == pytest.approx(dq @ h[0] @ dq, rel=1e-9)


def test_svm_fit_save_load_and_scores(small, tmp_path, panda):
    m = fit_svm(small / "train", SVMTrainConfig(rows=1500, c=10.0, gamma=3.0, seed=0),
                tmp_path / "svm.npz")
    back = load_svm(tmp_path / "svm.npz", robot=panda)
    q = panda.sample_uniform(np.random.default_rng(2), 50)
    np.testing.assert_allclose(back.value(q), m.value(q), rtol=1e-12)
    # Its decision agrees with scikit-learn's own decision function.
    from sklearn.svm import SVC

    ds = load_dataset(small / "train")
    idx = np.sort(np.random.default_rng(0).choice(len(ds), size=1500, replace=False))
    u = (np.asarray(ds.q)[idx] - m.center) / m.scale
    clf = SVC(kernel="rbf", C=10.0, gamma=3.0).fit(u, ~np.asarray(ds.collided)[idx])
    np.testing.assert_allclose(m.value(q), clf.decision_function((q - m.center) / m.scale),
                               rtol=1e-8, atol=1e-8)
    nb = load_dataset(small / "near")
    s = sklearn_scores(back.value(np.asarray(nb.q)), np.asarray(nb.collided))
    assert 0.6 < s["roc_auc"] <= 1.0 and 0.0 < s["pr_auc"] <= 1.0


def _cli(*args: str):
    return runner.invoke(app, ["refine", *args], env={"COLUMNS": "150"})


def test_cli_refine_runs(small, tmp_path):
    out = tmp_path / "cli.npz"
    r = _cli("--model", str(small / "bad.npz"), "--data", str(small / "train"), "--out",
             str(out), "--rounds", "1", "--per-round", "600", "--certify-n", "200",
             "--replay-rows", "2000", "--epochs-per-round", "1", "--seed", "5",
             "--exploit", "0.2", "--levels=-0.5,0,1", "--level-shares", "1,1,1")
    assert r.exit_code == 0, r.output
    assert out.is_file() and "wrote" in r.output
    ds = load_dataset(tmp_path / "cli.refine-data")
    assert len(ds) == 600 and ds.manifest["config"]["refine"]["exploit_fraction"] == 0.2
    # An existing output is not overwritten without --force.
    r = _cli("--model", str(small / "bad.npz"), "--data", str(small / "train"), "--out",
             str(out), "--rounds", "1")
    assert r.exit_code == 2 and "--force" in r.output


def _one_line_error(r, needle: str) -> None:
    assert r.exit_code == 2, r.output
    assert needle in r.output
    assert "Traceback" not in r.output
    assert len([ln for ln in r.output.strip().splitlines() if ln.strip()]) == 1, r.output


def test_cli_refine_errors(small, tmp_path, panda):
    base = ["--data", str(small / "train"), "--out", str(tmp_path / "x.npz")]
    _one_line_error(_cli("--model", str(small / "bad.npz"), *base, "--rounds", "0"), "rounds")
    _one_line_error(_cli("--model", str(small / "bad.npz"), *base, "--seed", "-1"), "seed")
    _one_line_error(_cli("--model", str(small / "bad.npz"), *base, "--device", "tpu"), "device")
    _one_line_error(_cli("--model", str(small / "bad.npz"), *base, "--lr", "0"), "learning rate")
    assert not (tmp_path / "x.refine").exists()  # validation comes before any work
    _one_line_error(_cli("--model", str(small / "bad.npz"), "--data", str(tmp_path / "nope"),
                         "--out", str(tmp_path / "x.npz")), "not found")
    _one_line_error(_cli("--model", str(tmp_path / "none.npz"), *base), "not found")
    meta, arrays = read_model_file(small / "bad.npz")
    meta["robot"] = dict(meta["robot"], urdf_sha256="f" * 64)
    for k in ("array_sha256", "meta_sha256"):
        meta.pop(k)
    write_model_file(tmp_path / "other.npz", arrays, meta)
    _one_line_error(_cli("--model", str(tmp_path / "other.npz"), *base), "robot")

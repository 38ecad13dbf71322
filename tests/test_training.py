"""Tiny end-to-end training runs (seconds): sane accuracy, resumable checkpoints, export."""

from __future__ import annotations

import numpy as np
import pytest

from boundary_learn import load_dataset, load_model
from boundary_learn.errors import ConfigError
from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
from boundary_learn.sampling.jsdf import JsdfSamplerConfig, sample_jsdf
from boundary_learn.training.jsdf import JsdfTrainConfig, train_jsdf
from boundary_learn.training.loop import LoopConfig
from boundary_learn.training.sca import SCATrainConfig, train_sca


@pytest.fixture(scope="module")
def sca_data(panda, tmp_path_factory):
    root = tmp_path_factory.mktemp("sca")
    sample_self_collision(panda, SelfCollisionSamplerConfig(
        n=6000, strategy="boundary", shard_size=3000, seed=10), root / "train", workers=2)
    sample_self_collision(panda, SelfCollisionSamplerConfig(
        n=3000, strategy="uniform", shard_size=3000, seed=11, distances=True), root / "uniform")
    sample_self_collision(panda, SelfCollisionSamplerConfig(
        n=2000, strategy="boundary", shard_size=2000, seed=12), root / "near")
    return root


def _cfg(form="classification", epochs=40, minutes=None):
    return SCATrainConfig(form=form, hidden=(48, 48), loop=LoopConfig(
        epochs=epochs, batch_size=256, lr=1e-2, patience=50, minutes=minutes, seed=0,
        device="cpu"))


@pytest.mark.parametrize("form", ["classification", "distance"])
def test_tiny_sca_training_is_sane(sca_data, tmp_path, form, panda):
    r = train_sca(sca_data / "train", tmp_path / "m.npz", _cfg(form),
                  uniform_test=sca_data / "uniform", near_test=sca_data / "near")
    m = load_model(tmp_path / "m.npz", robot=panda)
    met = r["metrics"]
    assert met["uniform"]["rows"] == 3000
    # Far better than chance on balanced held-out boundary data (trivial: 50 %).
    nb = load_dataset(sca_data / "near")
    acc = ((m.value(nb.q) > 0) == ~nb.collided).mean()
    assert acc > 0.6, acc
    assert met["uniform"]["accuracy"] > 0.85
    assert met["uniform_at_margin"]["fnr"] == 0.0
    assert m.meta["training"]["data_manifest_sha256"]
    assert m.meta["form"] == form and m.meta["robot"]["urdf_sha256"] == panda.urdf_sha256
    if form == "distance":
        assert "m (clipped" in m.meta["units"]["output"]


def test_checkpoint_resume_equals_uninterrupted(sca_data, tmp_path):
    full = train_sca(sca_data / "train", tmp_path / "full.npz", _cfg(epochs=6))
    # Interrupted: a tiny wall-clock budget stops after the first epoch; re-run resumes.
    part = train_sca(sca_data / "train", tmp_path / "part.npz", _cfg(epochs=6, minutes=1e-6))
    assert part["training"]["epochs_run"] == 1
    again = train_sca(sca_data / "train", tmp_path / "part.npz", _cfg(epochs=6))
    assert again["training"]["epochs_run"] == 6 == full["training"]["epochs_run"]
    a, b = load_model(tmp_path / "full.npz"), load_model(tmp_path / "part.npz")
    for wa, wb in zip(a.net.weights, b.net.weights, strict=True):
        np.testing.assert_allclose(wa, wb, rtol=0, atol=1e-6)
    # A different configuration refuses to reuse the checkpoint.
    with pytest.raises(ConfigError, match="different training configuration"):
        train_sca(sca_data / "train", tmp_path / "part.npz",
                  SCATrainConfig(hidden=(16,), loop=LoopConfig(epochs=6, device="cpu")))


def test_corrupted_checkpoint_is_named_and_kept(sca_data, tmp_path):
    """Library path (the CLI checks beforehand): a damaged checkpoint is one ConfigError naming
    the file, not a BadZipFile, and the file is left as it was."""
    import hashlib

    ckpt = tmp_path / "m.npz.ckpt.npz"
    ckpt.write_bytes(b"PK\x03\x04 not really a zip file")
    before = hashlib.sha256(ckpt.read_bytes()).hexdigest()
    with pytest.raises(ConfigError, match=r"checkpoint .*m\.npz\.ckpt\.npz is unreadable"):
        train_sca(sca_data / "train", tmp_path / "m.npz", _cfg(epochs=1))
    assert hashlib.sha256(ckpt.read_bytes()).hexdigest() == before
    assert not (tmp_path / "m.npz").exists()


def test_distance_form_needs_distances(panda, tmp_path):
    sample_self_collision(panda, SelfCollisionSamplerConfig(n=500, shard_size=500), tmp_path / "d")
    with pytest.raises(ConfigError, match="distances"):
        train_sca(tmp_path / "d", tmp_path / "m.npz", _cfg("distance", epochs=1))


def test_tiny_structured_jsdf(panda, tmp_path):
    sample_jsdf(panda, JsdfSamplerConfig(configs=30, points_per_config=900, configs_per_shard=15,
                                         seed=0), tmp_path / "train")
    sample_jsdf(panda, JsdfSamplerConfig(configs=4, points_per_config=900, configs_per_shard=4,
                                         seed=1), tmp_path / "test")
    cfg = JsdfTrainConfig(hidden=(32, 32), loop=LoopConfig(epochs=15, batch_size=1024, lr=5e-3,
                                                            device="cpu"))
    r = train_jsdf(tmp_path / "train", tmp_path / "j.npz", cfg, test=tmp_path / "test")
    m = load_model(tmp_path / "j.npz", robot=panda)
    assert m.link_names == [f"panda_link{i}" for i in range(8)] + ["panda_hand"]
    assert r["metrics"]["worst_near_mae_cm"] < 3.0  # seconds of training; shipped model: mm
    ts = load_dataset(tmp_path / "test")
    v = m.value(ts.q[:100], ts.points[:100])
    assert np.abs(v - ts.distances[:100]).mean() < 0.05

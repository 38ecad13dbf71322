"""JSDF data: exact distances (vs trimesh and the posed world meshes), resume, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from boundary_learn import load_dataset
from boundary_learn.errors import ConfigError
from boundary_learn.sampling.jsdf import JsdfSamplerConfig, body_geometry, jsdf_bodies, sample_jsdf
from boundary_learn_cli.main import app


def test_bodies_merge_locked_fingers_into_hand(panda):
    b = jsdf_bodies(panda)
    assert list(b) == [f"panda_link{i}" for i in range(8)] + ["panda_hand"]
    assert b["panda_hand"] == ["panda_hand", "panda_leftfinger", "panda_rightfinger"]


@pytest.fixture(scope="module")
def small_jsdf(panda, tmp_path_factory):
    out = tmp_path_factory.mktemp("jsdf") / "d"
    cfg = JsdfSamplerConfig(configs=12, points_per_config=450, configs_per_shard=5, seed=3)
    s = sample_jsdf(panda, cfg, out, workers=1)
    return out, s, cfg


def test_dataset_layout_and_mix(small_jsdf, panda):
    out, s, cfg = small_jsdf
    ds = load_dataset(out, robot=panda)
    assert len(ds) == 12 * 450 == s["rows"]
    assert ds.q.shape == (5400, 7) and ds.points.shape == (5400, 3)
    assert ds.distances.shape == (5400, 9)
    assert ds.link_names[-1] == "panda_hand"
    # Each configuration repeats for its points; widened joint range is respected.
    assert np.all(ds.q[:450] == ds.q[0])
    span = panda.upper - panda.lower
    assert np.all(ds.q >= panda.lower - 0.05 * span - 1e-12)
    # Every body has inside points and near-surface points.
    for i in range(9):
        d = ds.distances[:, i]
        assert (d < 0).sum() > 0.05 * 5400 / 9
        assert (np.abs(d) < 0.03).sum() > 0.3 * 5400 / 9
    assert ds.manifest["config"]["sampler"]["frac_near"] == cfg.frac_near


def test_distances_equal_world_posed_meshes_and_trimesh(small_jsdf, panda):
    out, _, _ = small_jsdf
    ds = load_dataset(out)
    rng = np.random.default_rng(0)
    rows = rng.choice(len(ds), 60, replace=False)
    for li, link in enumerate(["panda_link2", "panda_link5"]):
        col = ds.link_names.index(link)
        for r in rows[:30] if li == 0 else rows[30:]:
            world_mesh = panda.geometry[link].mesh.copy().apply_transform(
                panda.fk(ds.q[r], [link])[0]
            )
            ref = -trimesh.proximity.signed_distance(world_mesh, ds.points[r][None])[0]
            assert abs(ref - ds.distances[r, col]) < 1e-6


def test_hand_body_is_min_over_pieces(small_jsdf, panda):
    out, _, _ = small_jsdf
    ds = load_dataset(out)
    hand = body_geometry(panda)[-1]
    tf = panda.fk(ds.q[:200], ["panda_hand"])[:, 0]
    local = np.einsum("bki,bk->bi", tf[:, :3, :3], ds.points[:200] - tf[:, :3, 3])
    brute = np.min(np.stack([p(local) for p in hand.pieces]), axis=0)
    np.testing.assert_allclose(ds.distances[:200, -1], brute, atol=1e-12)


def test_resume_gives_same_dataset(panda, tmp_path, small_jsdf):
    out, _, cfg = small_jsdf
    part = tmp_path / "part"
    # Simulate an interruption: run, then delete the last two shards and their manifest entries.
    sample_jsdf(panda, cfg, part, workers=2)
    import json

    m = json.loads((part / "manifest.json").read_text())
    for sh in m["shards"][1:]:
        (part / sh["file"]).unlink()
    m["shards"] = m["shards"][:1]
    m["complete"] = False
    (part / "manifest.json").write_text(json.dumps(m))
    s = sample_jsdf(panda, cfg, part, workers=1)
    assert s["new_rows"] == (5 + 2) * 450  # shards 1 and 2 (5 and 2 configurations)
    a, b = load_dataset(part), load_dataset(out)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.distances, b.distances)


def test_bad_input(panda, tmp_path):
    with pytest.raises(ConfigError, match="points-per-config"):
        sample_jsdf(panda, JsdfSamplerConfig(configs=2, points_per_config=0), tmp_path / "a")
    with pytest.raises(ConfigError, match="sum to 1"):
        JsdfSamplerConfig(frac_far=0.5).validate()
    r = CliRunner().invoke(app, ["sample", "jsdf", "--configs", "2", "--points-per-config", "0",
                                 "--out", str(tmp_path / "b")])
    assert r.exit_code != 0 and "points-per-config" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "b").exists()


def test_cli_jsdf(tmp_path):
    r = CliRunner().invoke(app, ["sample", "jsdf", "--configs", "4", "--points-per-config", "90",
                                 "--out", str(tmp_path / "j"), "--workers", "1",
                                 "--configs-per-shard", "2"], env={"COLUMNS": "160"})
    assert r.exit_code == 0, r.output
    assert "point-link distances/s" in r.output and "panda_hand" in r.output

"""Dataset directories: determinism, resume after kill -9, checksums, identity checks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from boundary_learn import load_dataset
from boundary_learn.errors import (
    DatasetConfigMismatchError,
    DatasetCorruptedError,
    DatasetError,
    RobotMismatchError,
)
from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision


def _shards(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.glob("shard-*.npy"))}


def test_uniform_dataset_api(panda, tmp_path):
    cfg = SelfCollisionSamplerConfig(n=3000, shard_size=1000, distances=True, seed=3)
    s = sample_self_collision(panda, cfg, tmp_path / "u", workers=1)
    ds = load_dataset(tmp_path / "u", robot=panda)
    assert len(ds) == 3000 == s["rows"]
    assert ds.q.shape == (3000, 7) and ds.q.dtype == np.float64
    assert ds.collided.dtype == bool and ds.min_distance.shape == (3000,)
    assert np.all(ds.q >= panda.lower) and np.all(ds.q <= panda.upper)
    assert ds.joint_names == list(panda.joint_names)
    assert ((ds.min_distance < 0) == ds.collided).mean() > 0.999
    m = ds.manifest
    assert m["robot"]["urdf_sha256"] == panda.urdf_sha256
    assert m["robot"]["pair_set_sha256"] == panda.pair_set_sha256  # the checked link pairs
    assert m["robot"]["allowed_pairs"] == m["config"]["allowed_pairs"]
    assert m["config"]["sampler"]["seed"] == 3 and m["complete"]
    assert m["counts"]["collided"] == int(ds.collided.sum())
    assert all(len(sh["sha256"]) == 64 for sh in m["shards"])
    # Memory-mapped, no pickle.
    arr = np.load(tmp_path / "u" / "shard-00000.npy", mmap_mode="r", allow_pickle=False)
    assert isinstance(arr, np.memmap)


def test_no_distances_gives_nan(panda, tmp_path):
    sample_self_collision(panda, SelfCollisionSamplerConfig(n=500, shard_size=500), tmp_path / "x")
    assert np.isnan(load_dataset(tmp_path / "x").min_distance).all()


def test_boundary_dataset_balance_and_bands(panda, tmp_path):
    cfg = SelfCollisionSamplerConfig(n=4000, strategy="boundary", shard_size=2000, seed=1)
    s = sample_self_collision(panda, cfg, tmp_path / "b", workers=1)
    ds = load_dataset(tmp_path / "b")
    assert s["collided"] == 2000
    free_d = ds.min_distance[~ds.collided]
    near = (free_d >= 0.001) & (free_d <= 0.05)
    assert near.sum() >= round(2000 * 0.7)  # the near quota, plus uniform rows that fall in it
    assert np.all(ds.min_distance[ds.collided] <= 0)
    assert np.all(np.isfinite(ds.min_distance))
    # Labels are exact: re-label a subset from scratch.
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    lab = SelfCollisionLabeler(panda, "mesh")
    np.testing.assert_array_equal(lab.collided(ds.q[:500]), ds.collided[:500])


def test_workers_do_not_change_the_result(panda, tmp_path):
    cfg = SelfCollisionSamplerConfig(n=3000, strategy="boundary", shard_size=1000, seed=7)
    sample_self_collision(panda, cfg, tmp_path / "w1", workers=1)
    sample_self_collision(panda, cfg, tmp_path / "w2", workers=2)
    assert _shards(tmp_path / "w1") == _shards(tmp_path / "w2")


def test_rerun_complete_dataset_is_noop(panda, tmp_path):
    cfg = SelfCollisionSamplerConfig(n=1000, shard_size=500)
    sample_self_collision(panda, cfg, tmp_path / "d")
    before = _shards(tmp_path / "d")
    s = sample_self_collision(panda, cfg, tmp_path / "d")
    assert s["new_rows"] == 0 and _shards(tmp_path / "d") == before


def test_existing_dir_with_other_config_is_refused(panda, ur5, tmp_path):
    sample_self_collision(panda, SelfCollisionSamplerConfig(n=500, shard_size=500), tmp_path / "d")
    before = _shards(tmp_path / "d")
    manifest = (tmp_path / "d" / "manifest.json").read_text()
    with pytest.raises(DatasetConfigMismatchError, match="seed"):
        sample_self_collision(
            panda, SelfCollisionSamplerConfig(n=500, shard_size=500, seed=1), tmp_path / "d"
        )
    with pytest.raises(DatasetConfigMismatchError, match="robot"):
        sample_self_collision(
            ur5, SelfCollisionSamplerConfig(n=500, shard_size=500), tmp_path / "d"
        )
    assert _shards(tmp_path / "d") == before
    assert (tmp_path / "d" / "manifest.json").read_text() == manifest


def test_nonempty_dir_without_manifest_is_refused(panda, tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "precious.txt").write_text("keep me")
    with pytest.raises(DatasetError, match="not empty"):
        sample_self_collision(
            panda, SelfCollisionSamplerConfig(n=10, shard_size=10), tmp_path / "d"
        )
    assert (tmp_path / "d" / "precious.txt").read_text() == "keep me"


def test_corrupted_shard_is_detected_and_regenerated(panda, tmp_path):
    cfg = SelfCollisionSamplerConfig(n=1000, shard_size=500)
    sample_self_collision(panda, cfg, tmp_path / "d")
    good = _shards(tmp_path / "d")
    shard = tmp_path / "d" / "shard-00001.npy"
    raw = bytearray(shard.read_bytes())
    raw[-3] ^= 0xFF
    shard.write_bytes(bytes(raw))
    with pytest.raises(DatasetCorruptedError, match=r"shard-00001\.npy fails its checksum"):
        load_dataset(tmp_path / "d")
    # Re-running the generating command repairs it (deterministic shards).
    s = sample_self_collision(panda, cfg, tmp_path / "d")
    assert s["new_rows"] == 500
    assert _shards(tmp_path / "d") == good


def test_dataset_of_another_robot(panda, ur5, tmp_path):
    sample_self_collision(panda, SelfCollisionSamplerConfig(n=100, shard_size=100), tmp_path / "d")
    with pytest.raises(RobotMismatchError, match="panda"):
        load_dataset(tmp_path / "d", robot=ur5)


def test_missing_dir_and_incomplete(panda, tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        load_dataset(tmp_path / "nothing")
    (tmp_path / "e").mkdir()
    with pytest.raises(DatasetError, match="no manifest"):
        load_dataset(tmp_path / "e")


def _manifest_shards(path: Path) -> int:
    try:
        return len(json.loads((path / "manifest.json").read_text())["shards"])
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return 0


def test_resume_after_kill_9_equals_uninterrupted(tmp_path):
    args = [
        sys.executable, "-m", "boundary_learn", "sample", "self-collision", "--n", "24000",
        "--strategy", "boundary", "--shard-size", "1000", "--seed", "5", "--workers", "1",
    ]
    env = {**os.environ, "COLUMNS": "120"}
    full = tmp_path / "full"
    subprocess.run([*args, "--out", str(full)], check=True, env=env, capture_output=True)
    part = tmp_path / "part"
    proc = subprocess.Popen([*args, "--out", str(part)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    t0 = time.time()
    while _manifest_shards(part) < 3 and time.time() - t0 < 120:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_done = _manifest_shards(part)
    assert 3 <= n_done < 24, "the run must be killed mid-way"
    # No partial shard is visible: every shard file is a complete array.
    for f in part.glob("shard-*.npy"):
        assert len(np.load(f, allow_pickle=False)) == 1000
    with pytest.raises(DatasetError, match="incomplete"):
        load_dataset(part)
    r = subprocess.run([*args, "--out", str(part)], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "resumed" in r.stdout
    assert _shards(part) == _shards(full)
    a, b = load_dataset(part), load_dataset(full)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.collided, b.collided)
    assert a.manifest["counts"] == b.manifest["counts"]

"""Training device selection and the streaming (memory-mapped, shard-aware) batch sampler.

There is no GPU here: ``auto`` is tested to resolve to CPU, and the CUDA request is tested by
monkeypatching ``torch.cuda.is_available`` (nothing is run on CUDA).
"""

from __future__ import annotations

import json
import mmap
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from boundary_learn import load_dataset, load_model
from boundary_learn.dataset.store import DatasetWriter
from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
from boundary_learn.training.loop import LoopConfig, pick_device
from boundary_learn.training.sca import SCATrainConfig, train_sca
from boundary_learn.training.streaming import SCABatches, ShardedRows, epoch_order

SCA_FIELDS = [
    {"name": "q", "dtype": "<f8", "shape": [7], "unit": "rad"},
    {"name": "collided", "dtype": "|b1", "shape": [], "unit": "bool"},
    {"name": "min_distance", "dtype": "<f8", "shape": [], "unit": "m"},
]


def write_synthetic_sca(out: Path, robot_identity: dict, n: int, shard: int, seed: int = 0
                        ) -> Path:
    """A self-collision dataset of ``n`` rows with random q in the joint limits and random labels
    (for memory/plumbing tests only; written with the store API, shards of ``shard`` rows)."""
    n_shards = -(-n // shard)
    w = DatasetWriter(out, "self_collision", robot_identity,
                      {"sampler": {"n": n, "synthetic": True, "seed": seed}}, SCA_FIELDS, n_shards)
    lo, hi = np.asarray(robot_identity["lower"]), np.asarray(robot_identity["upper"])
    for i in range(n_shards):
        rng = np.random.default_rng([seed, i])
        m = min(shard, n - i * shard)
        q = rng.uniform(lo, hi, size=(m, len(lo)))
        d = rng.normal(0.0, 0.05, size=m)
        w.write_shard(i, {"q": q, "collided": d < 0, "min_distance": d})
    w.finish({"rows": n})
    return out


@pytest.fixture(scope="module")
def small(panda, tmp_path_factory):
    root = tmp_path_factory.mktemp("dev")
    sample_self_collision(panda, SelfCollisionSamplerConfig(
        n=3000, strategy="boundary", shard_size=700, seed=21), root / "train", workers=1)
    return root / "train"


def _cfg(form="classification", epochs=3, device="cpu", minutes=None):
    return SCATrainConfig(form=form, hidden=(32, 32), loop=LoopConfig(
        epochs=epochs, batch_size=128, lr=1e-2, patience=50, seed=3, device=device,
        minutes=minutes))


def test_device_auto_is_cpu_here_and_recorded(small, tmp_path):
    assert not torch.cuda.is_available()
    assert pick_device("auto") == torch.device("cpu")
    r = train_sca(small, tmp_path / "m.npz", _cfg(epochs=1, device="auto"))
    assert r["training"]["device"] == "cpu"
    assert load_model(tmp_path / "m.npz").meta["training"]["device"] == "cpu"
    assert load_model(tmp_path / "m.npz").meta["training"]["data_access"].startswith("streamed")


def test_auto_asks_for_cuda_when_available(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert pick_device("auto") == torch.device("cuda")
    assert pick_device("cuda:1") == torch.device("cuda", 1)


def test_streamed_batches_are_created_on_the_requested_device(small):
    rows = ShardedRows(load_dataset(small))
    src = SCABatches(rows, np.arange(len(rows)), "distance", 0.1, torch.device("meta"))
    q, t = src.batch(torch.arange(10))
    assert q.device.type == "meta" and t.device.type == "meta"
    assert q.shape == (10, 7) and q.dtype == torch.float32 and t.dtype == torch.float32


class _Recorder(SCABatches):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.seen: list[np.ndarray] = []

    def batch(self, pos):
        self.seen.append(self.index[pos.numpy()])
        return super().batch(pos)


def test_epoch_covers_every_row_once_across_shards_deterministically(small):
    ds = load_dataset(small)
    rows = ShardedRows(ds)
    assert len(ds.shard_files()) == 5 and len(rows) == 3000
    ti = np.random.default_rng(0).permutation(3000)[60:]
    rec = _Recorder(rows, ti, "classification", 0.1, torch.device("cpu"))
    for epoch in (0, 1):
        rec.seen.clear()
        perm = epoch_order(rec.n_rows, 3, epoch)
        for s in range(0, rec.n_rows, 128):
            rec.batch(perm[s : s + 128])
        got = np.concatenate(rec.seen)
        assert np.array_equal(np.sort(got), np.sort(ti))  # every training row exactly once
        # batches mix shards: the first batch draws from all 5 shards
        assert len(np.unique(np.searchsorted(rows.offsets, rec.seen[0], side="right"))) == 5
        if epoch == 0:
            first = got.copy()
    assert not np.array_equal(first, got)  # a new order each epoch
    assert torch.equal(epoch_order(2940, 3, 1), epoch_order(2940, 3, 1))
    assert rows.releases > 0
    # gathered values are the stored rows (order kept, repeats allowed)
    idx = np.array([2999, 0, 699, 700, 700, 1401])
    g = rows.gather(idx, ("q", "min_distance"))
    np.testing.assert_array_equal(g["q"], np.asarray(ds.q)[idx])
    np.testing.assert_array_equal(g["min_distance"], np.asarray(ds.min_distance)[idx])
    with pytest.raises(IndexError):
        rows.gather(np.array([3000]), ("q",))


@pytest.mark.parametrize("form", ["classification", "distance"])
def test_streaming_training_is_bit_identical_to_in_memory(small, tmp_path, form):
    a = train_sca(small, tmp_path / "s.npz", _cfg(form), stream=True)
    b = train_sca(small, tmp_path / "m.npz", _cfg(form), stream=False)
    assert a["training"]["data_access"] != b["training"]["data_access"]
    ma, mb = load_model(tmp_path / "s.npz"), load_model(tmp_path / "m.npz")
    for wa, wb in zip(ma.net.weights, mb.net.weights, strict=True):
        np.testing.assert_array_equal(wa, wb)
    assert a["metrics"] == b["metrics"]


def test_streamed_max_rows_and_resume_equal_uninterrupted(small, tmp_path):
    cfg = _cfg(epochs=4)
    cfg.max_rows = 2100  # ends inside shard 3
    full = train_sca(small, tmp_path / "full.npz", cfg)
    assert full["training"]["train_rows"] + full["training"]["val_rows"] == 2100
    part_cfg = _cfg(epochs=4, minutes=1e-6)
    part_cfg.max_rows = 2100
    assert train_sca(small, tmp_path / "p.npz", part_cfg)["training"]["epochs_run"] == 1
    again = train_sca(small, tmp_path / "p.npz", cfg)
    assert again["training"]["epochs_run"] == 4
    for wa, wb in zip(load_model(tmp_path / "full.npz").net.weights,
                      load_model(tmp_path / "p.npz").net.weights, strict=True):
        np.testing.assert_array_equal(wa, wb)


RSS_SCRIPT = textwrap.dedent("""
    import json, resource, sys
    from boundary_learn.training.loop import LoopConfig
    from boundary_learn.training.sca import SCATrainConfig, train_sca
    data, out, stream = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
    cfg = SCATrainConfig(hidden=(16,), loop=LoopConfig(epochs=1, batch_size=8192, device="cpu"))
    r = train_sca(data, out, cfg, stream=stream)
    # VmHWM, not ru_maxrss: Linux carries the parent's ru_maxrss over fork + exec, so a child
    # of a big pytest process would report the parent's peak; VmHWM belongs to this image.
    hwm = [ln for ln in open("/proc/self/status") if ln.startswith("VmHWM:")]
    kib = int(hwm[0].split()[1]) if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"maxrss_kib": kib,
                      "rows": r["training"]["train_rows"] + r["training"]["val_rows"]}))
""")


def peak_rss_kib(data: Path, out: Path, stream: bool) -> dict:
    p = subprocess.run([sys.executable, "-c", RSS_SCRIPT, str(data), str(out),
                        "1" if stream else "0"], capture_output=True, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_streaming_peak_rss_stays_below_dataset_size(panda, tmp_path):
    n = 1_500_000
    big = write_synthetic_sca(tmp_path / "big", panda.identity(), n, 100_000)
    tiny = write_synthetic_sca(tmp_path / "tiny", panda.identity(), 20_000, 10_000)
    base = peak_rss_kib(tiny, tmp_path / "t.npz", True)["maxrss_kib"]  # interpreter + torch
    got = peak_rss_kib(big, tmp_path / "b.npz", True)
    old = peak_rss_kib(big, tmp_path / "o.npz", False)  # the in-memory path, for contrast
    assert got["rows"] == old["rows"] == n
    f32_kib = n * (7 + 1 + 1) * 4 / 1024  # the dataset in float32: 54 MB
    print(f"peak RSS over baseline: streamed {(got['maxrss_kib'] - base) / 1024:.0f} MiB, "
          f"in memory {(old['maxrss_kib'] - base) / 1024:.0f} MiB, float32 size "
          f"{f32_kib / 1024:.0f} MiB")
    # What grows with the rows is index bookkeeping (split permutation + epoch order, int64:
    # 16 B/row = 0.44 × the float32 size) and, fixed, the 65 536-row validation forward pass
    # (≈ 50 MB). Measured: 5 M rows +130 MB over the small run (0.79 × their float32 size), 1.5 M
    # rows no measurable excess; the in-memory path +217 MB at 1.5 M rows.
    bound = 0.5 * f32_kib + 64 * 1024
    assert got["maxrss_kib"] - base < bound, (got, base, f32_kib)
    assert old["maxrss_kib"] - base > bound, (old, base)  # the bound tells the two paths apart


def _rss_file_kib() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("RssFile:"):
            return int(line.split()[1])
    raise AssertionError("no RssFile")


@pytest.mark.skipif(not Path("/proc/self/status").is_file() or not hasattr(mmap, "MADV_DONTNEED"),
                    reason="needs Linux /proc and madvise")
def test_gathered_pages_leave_the_resident_set(panda, tmp_path):
    """Random rows of a 300 k-row (19.5 MB) set: kept mappings grow the resident set by most of
    the file, released ones by at most about one 30 k-row (2 MB) shard."""
    ds = load_dataset(write_synthetic_sca(tmp_path / "r", panda.identity(), 300_000, 30_000))
    idx = np.random.default_rng(1).permutation(300_000)[:4096]
    grew = {}
    for release in (True, False):
        rows = ShardedRows(ds, release=release)
        before = _rss_file_kib()
        rows.gather(idx, ("q", "collided"))
        grew[release] = _rss_file_kib() - before
    assert grew[False] > 8 * 1024, grew
    assert grew[True] < 4 * 1024, grew

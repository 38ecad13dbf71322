"""Checks run before training starts: options, devices, datasets, test sets, checkpoints.

Everything here raises :class:`~boundary_learn.errors.ConfigError` (or a dataset error) with one
line naming the option / file / value and what to do — before any epoch runs, so a wrong test set
or a degenerate dataset never costs a training run (and never leaves a run without its model).
Torch is imported only by :func:`check_device`.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np

from boundary_learn.dataset.store import Dataset, check_robot, load_dataset
from boundary_learn.errors import ConfigError, DatasetError


def check_options(
    *, lr: float, seed: int, max_rows: int | None, minutes: float | None = None,
    epochs: int | None = None, batch_size: int | None = None,
) -> None:
    """Finite positive learning rate and budget, seed ≥ 0, ``max_rows`` > 0."""
    if not (math.isfinite(lr) and lr > 0):
        raise ConfigError(f"--lr must be a finite number > 0, got {lr}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    if max_rows is not None and max_rows <= 0:
        raise ConfigError(f"--max-rows must be > 0 (or left out for all rows), got {max_rows}")
    if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
        raise ConfigError(f"--minutes must be a finite number > 0, got {minutes}")
    if epochs is not None and epochs < 1:
        raise ConfigError(f"--epochs must be >= 1, got {epochs}")
    if batch_size is not None and batch_size < 1:
        raise ConfigError(f"--batch-size must be >= 1, got {batch_size}")


def check_device(device: str) -> str:
    """``cpu``, ``auto`` or an available ``cuda[:N]``; returns the name."""
    d = device.strip().lower()
    if d in ("cpu", "auto"):
        return d
    if d == "cuda" or d.startswith("cuda:"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                f"--device {device}: CUDA is not available here (torch {torch.__version__}, "
                "no CUDA device); use --device cpu (or auto)"
            )
        if d.startswith("cuda:"):
            idx = d.split(":", 1)[1]
            if not idx.isdigit() or int(idx) >= torch.cuda.device_count():
                raise ConfigError(
                    f"--device {device}: no such CUDA device (this machine has "
                    f"{torch.cuda.device_count()}); use cuda:0 … or cpu"
                )
        return d
    raise ConfigError(f"--device must be cpu, cuda, cuda:N or auto, got {device!r}")


def open_training_data(data: Path, kind: str) -> Dataset:
    """The dataset ``data`` (verified) if it is of ``kind``."""
    ds = load_dataset(data)
    if ds.manifest["kind"] != kind:
        raise ConfigError(
            f"--data {data} is a {ds.manifest['kind']} dataset; this trainer needs {kind} data"
        )
    if len(ds) == 0:
        raise ConfigError(f"--data {data} has no rows")
    return ds


def check_sca_classes(ds: Dataset, max_rows: int | None, form: str) -> None:
    """Refuse a self-collision dataset whose (first ``max_rows``) rows are all of one class.

    Reads the columns in chunks from the memory-mapped shards (nothing dataset-sized stays)."""
    from boundary_learn.training.streaming import ShardedRows

    rows = ShardedRows(ds, max_rows)
    n, c, finite = len(rows), 0, True
    names = ("collided", "min_distance") if form == "distance" else ("collided",)
    for ch in rows.chunks(names, 1 << 20):
        c += int(np.count_nonzero(ch["collided"]))
        if form == "distance":
            finite = finite and bool(np.all(np.isfinite(ch["min_distance"])))
    if form == "classification" and (c == 0 or c == n):
        which = "collided" if c == n else "free"
        hint = (
            "the robot's allowed pairs likely include a pair that always touches (see "
            "`boundary-learn robot info`; disable it in the SRDF)"
            if c == n else "sample with --strategy boundary to get collided rows"
        )
        raise ConfigError(
            f"--data {ds.path}: all {n} rows{' used' if max_rows else ''} are {which}: a "
            f"classifier cannot learn a boundary from one class; {hint}"
        )
    if form == "distance":
        if not finite:
            raise ConfigError(
                f"--data {ds.path} has rows without distances; the distance form needs a dataset "
                "sampled with --distances (or the boundary strategy)"
            )


def _has_distances(ds: Dataset) -> bool:
    s = ds.manifest.get("config", {}).get("sampler", {})
    return bool(s.get("distances")) or s.get("strategy") == "boundary"


def check_test_set(
    path: Path, *, option: str, kind: str, train: Dataset, need_distances: bool = False
) -> Dataset:
    """A test dataset for ``train``: same kind, robot (URDF hash), joint order (and links)."""
    try:
        ts = load_dataset(path)
    except DatasetError as e:
        raise type(e)(f"{option}: {e}") from None
    if ts.manifest["kind"] != kind:
        raise ConfigError(
            f"{option} {path} is a {ts.manifest['kind']} dataset; it must be {kind} data"
        )
    check_robot(ts.manifest["robot"], train.manifest["robot"], what=f"{option} {path}")
    if kind == "jsdf" and ts.link_names != train.link_names:
        raise ConfigError(
            f"{option} {path} has links {ts.link_names}, the training data {train.link_names}"
        )
    if need_distances and not _has_distances(ts):
        raise ConfigError(
            f"{option} {path} has no distances (sampled without --distances); the "
            "near-boundary test set is selected by |distance|: sample it with --distances or "
            "--strategy boundary"
        )
    if len(ts) == 0:
        raise ConfigError(f"{option} {path} has no rows")
    return ts


def check_sca_test_sets(
    uniform_test: Path | None, near_test: Path | None, train: Dataset, near_band_m: float = 0.02
) -> None:
    """Both or neither: the SCA report needs a uniform and a near-boundary test set."""
    if (uniform_test is None) != (near_test is None):
        given, missing = (("--uniform-test", "--near-test") if near_test is None
                          else ("--near-test", "--uniform-test"))
        raise ConfigError(
            f"{given} needs {missing} too (the test metrics use both); give both, or neither "
            "to report validation metrics only"
        )
    if uniform_test is not None and near_test is not None:
        check_test_set(uniform_test, option="--uniform-test", kind="self_collision", train=train)
        nt = check_test_set(near_test, option="--near-test", kind="self_collision",
                            train=train, need_distances=True)
        from boundary_learn.training.streaming import ShardedRows

        finite, near = True, False
        for ch in ShardedRows(nt).chunks(("min_distance",), 1 << 20):
            d = ch["min_distance"]
            finite = finite and bool(np.all(np.isfinite(d)))
            near = near or bool(np.any(np.abs(d) <= near_band_m))
        if not finite:
            raise ConfigError(f"--near-test {near_test} has rows without distances")
        if not near:
            raise ConfigError(
                f"--near-test {near_test} has no rows within {near_band_m} m of the boundary; "
                "the near-boundary metrics would be empty (sample it with --strategy boundary)"
            )


def check_checkpoint(ckpt: Path) -> None:
    """A resumable checkpoint must be a readable ``.npz`` with its metadata; name it if not."""
    if not ckpt.exists():
        return
    try:
        with np.load(ckpt, allow_pickle=False) as z:
            if "meta" not in z.files:
                raise ValueError("no 'meta' entry")
            json.loads(bytes(z["meta"]).decode())
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, UnicodeDecodeError,
            json.JSONDecodeError) as e:
        raise ConfigError(
            f"training checkpoint {ckpt} is corrupted ({type(e).__name__}: {e}); delete it to "
            "start this training over"
        ) from None


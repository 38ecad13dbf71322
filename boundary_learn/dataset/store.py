"""Sharded, checksummed, resumable dataset directories.

Layout of a dataset directory::

    DIR/manifest.json          schema version, kind, robot identity, generator config, seed,
                               field layout, counts, shard list (file, rows, sha256), complete
    DIR/shard-00000.npy        one structured numpy array per shard (no pickle; memory-mappable)
    ...

Writing is shard by shard and atomic: a shard is written to ``*.tmp``, fsynced and renamed, then
the manifest is rewritten the same way. A reader therefore never sees a partial shard, and a
generator that is interrupted (Ctrl-C, ``kill -9``) resumes by regenerating only the shards the
manifest does not list. Shard ``i`` is generated from ``SeedSequence([seed, i])`` alone, so the
result does not depend on interruptions or on the number of worker processes.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn._version import __version__
from boundary_learn.dataset.identity import (
    PAIR_FREE_KINDS,
    identity_for_kind,
    pair_set_mismatch,
    with_pair_set,
)
from boundary_learn.dataset.summary import jsdf_histogram, summarize
from boundary_learn.errors import (
    DatasetConfigMismatchError,
    DatasetCorruptedError,
    DatasetError,
    RobotMismatchError,
)

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.npy"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def _npy_bytes(arr: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def structured_dtype(fields: list[dict[str, Any]]) -> np.dtype:
    """Numpy structured dtype from the manifest's field list ``[{name, dtype, shape}]``."""
    return np.dtype([(f["name"], f["dtype"], tuple(f["shape"])) for f in fields])


@dataclass
class DatasetWriter:
    """Creates or resumes a dataset directory and writes shards atomically.

    Args:
        out: dataset directory.
        kind: dataset kind (``"self_collision"``, ``"jsdf"``).
        robot: robot identity (``RobotModel.identity()``; the pair set is left out for kinds
            that do not depend on it, :data:`~boundary_learn.dataset.identity.PAIR_FREE_KINDS`).
        config: generator configuration (everything that determines the content, seed included).
        fields: field layout ``[{name, dtype, shape, unit}]`` of every row.
        n_shards: number of shards the complete dataset has.
    """

    out: Path
    kind: str
    robot: dict[str, Any]
    config: dict[str, Any]
    fields: list[dict[str, Any]]
    n_shards: int
    manifest: dict[str, Any] = field(init=False)

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self.robot = identity_for_kind(self.robot, self.kind)  # jsdf: no pair set
        self.dtype = structured_dtype(self.fields)
        identity = {
            "kind": self.kind,
            "robot": self.robot,
            "config": self.config,
            "fields": self.fields,
            "n_shards": self.n_shards,
        }
        mpath = self.out / MANIFEST
        replaceable = False  # an empty dataset's manifest and unlisted shard files
        if self.out.exists() and not self.out.is_dir():
            raise DatasetError(f"output path {self.out} exists and is not a directory")
        if mpath.is_file():
            found = _read_manifest(self.out)  # as stored (resuming keeps its bytes' layout)
            old: dict[str, Any] | None = found
            diff = _diff(
                {k: found.get(k) for k in identity}, _comparable(identity, found)
            )
            if diff and not found.get("shards"):
                # Nothing was written under the old configuration (e.g. a run that failed before
                # its first shard): start over with the new one instead of blocking it.
                old = None
                replaceable = True
            elif diff:
                raise DatasetConfigMismatchError(
                    f"output directory {self.out} holds a dataset made with a different "
                    f"configuration or robot ({'; '.join(diff[:4])}); use another --out, or delete "
                    "it to start over"
                )
            if old is not None:
                self.manifest = old
                self._drop_unverifiable()
        else:
            old = None
        if old is None:
            # robot.srdf: allowed pairs computed for this dataset (written just before);
            # after an empty manifest, unlisted shard files (not data) are replaced too.
            if self.out.is_dir() and any(
                p.name != "robot.srdf"
                and not (replaceable and (p.name == MANIFEST or _is_shard_file(p.name)))
                for p in self.out.iterdir()
            ):
                raise DatasetError(
                    f"output directory {self.out} is not empty and has no {MANIFEST}; "
                    "refusing to write into it (choose an empty or new directory)"
                )
            self.out.mkdir(parents=True, exist_ok=True)
            self.manifest = {
                "schema_version": SCHEMA_VERSION,
                "toolkit_version": __version__,
                **json.loads(json.dumps(identity)),
                "shards": [],
                "counts": {},
                "complete": False,
                "created_unix": time.time(),
            }
            self._write_manifest()
        for tmp in self.out.glob("*.tmp"):
            tmp.unlink()

    def _drop_unverifiable(self) -> None:
        """Keep only listed shards whose file exists with the recorded checksum."""
        kept = []
        for s in self.manifest["shards"]:
            p = self.out / s["file"]
            if p.is_file() and sha256_bytes(p.read_bytes()) == s["sha256"]:
                kept.append(s)
        if len(kept) != len(self.manifest["shards"]):
            self.manifest["shards"] = kept
            self.manifest["complete"] = False
            self._write_manifest()

    @property
    def done_indices(self) -> set[int]:
        return {int(s["index"]) for s in self.manifest["shards"]}

    def pending(self) -> list[int]:
        done = self.done_indices
        return [i for i in range(self.n_shards) if i not in done]

    def write_shard(self, index: int, columns: dict[str, np.ndarray]) -> None:
        """Write shard ``index`` atomically from per-field arrays and record it in the manifest."""
        n = len(next(iter(columns.values())))
        arr = np.empty(n, dtype=self.dtype)
        for f in self.fields:
            arr[f["name"]] = columns[f["name"]]
        data = _npy_bytes(arr)
        name = shard_name(index)
        _atomic_write_bytes(self.out / name, data)
        shards = [s for s in self.manifest["shards"] if int(s["index"]) != index]
        shards.append({"index": index, "file": name, "rows": n, "sha256": sha256_bytes(data)})
        self.manifest["shards"] = sorted(shards, key=lambda s: s["index"])
        self._write_manifest()

    def finish(self, counts: dict[str, Any]) -> dict[str, Any]:
        """Mark the dataset complete (all shards present) and store summary counts."""
        missing = self.pending()
        if missing:
            raise DatasetError(f"cannot finish: shards {missing[:5]} missing")
        self.manifest["counts"] = counts
        self.manifest["complete"] = True
        self._write_manifest()
        return self.manifest

    def _write_manifest(self) -> None:
        data = json.dumps(self.manifest, indent=2, sort_keys=False).encode()
        _atomic_write_bytes(self.out / MANIFEST, data)


def _is_shard_file(name: str) -> bool:
    return (name.startswith("shard-") and name.endswith((".npy", ".npy.tmp"))) or (
        name.endswith(".tmp")
    )


def _diff(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{path}.{k}" if path else str(k))
        return out
    return [] if a == b else [f"{path}: existing {a!r} vs requested {b!r}"]


def _comparable(identity: dict[str, Any], found: dict[str, Any]) -> dict[str, Any]:
    """The requested identity as a manifest written before robot blocks recorded the pair set
    would hold it: ``robot.allowed_pairs`` / ``robot.pair_set_sha256`` are dropped when the
    stored block lacks them (its pairs, if any, are compared through ``config.allowed_pairs``),
    so such a dataset resumes under the toolkit that records them."""
    want = json.loads(json.dumps(identity))
    robot = found.get("robot")
    if isinstance(robot, dict) and isinstance(want.get("robot"), dict):
        for k in ("allowed_pairs", "pair_set_sha256"):
            if k not in robot:
                want["robot"].pop(k, None)
    return want


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The parsed ``manifest.json`` of a dataset directory (schema checked).

    The robot block always carries the pair set when the manifest records one anywhere:
    manifests written before ``robot.allowed_pairs`` / ``robot.pair_set_sha256`` existed get
    them from ``config.allowed_pairs`` (in the returned dict only; the file is not modified).
    """
    return with_pair_set(_read_manifest(path))


def _read_manifest(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    mp = p / MANIFEST
    if p.is_file():
        raise DatasetError(f"{p} is a file; a dataset is a directory with a {MANIFEST}")
    if not p.is_dir():
        raise DatasetError(f"dataset directory not found: {p}")
    if not mp.is_file():
        raise DatasetError(f"{p} is not a dataset directory (no {MANIFEST})")
    try:
        m = json.loads(mp.read_text())
    except json.JSONDecodeError as e:
        raise DatasetCorruptedError(f"{mp} is not valid JSON: {e}") from None
    if not isinstance(m, dict):
        raise DatasetCorruptedError(f"{mp} is not a JSON object (a dataset manifest is one); "
                                    "the file was replaced or edited: regenerate the dataset")
    if m.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(
            f"{p}: dataset schema version {m.get('schema_version')} is not supported "
            f"(this toolkit reads version {SCHEMA_VERSION})"
        )
    _check_manifest_shape(mp, m)
    return m


#: Dataset kinds this toolkit writes (``DatasetWriter(kind=...)``).
DATASET_KINDS = ("self_collision", "jsdf")


def _check_manifest_shape(mp: Path, m: dict[str, Any]) -> None:
    """The manifest's structure (an edited or damaged file is a one-line error, not a crash)."""
    def bad(what: str) -> DatasetCorruptedError:
        return DatasetCorruptedError(f"{mp}: {what} (the manifest was edited or damaged); "
                                     "regenerate the dataset with the command that made it")

    if m.get("kind") not in DATASET_KINDS:
        raise bad(f"unknown dataset kind {m.get('kind')!r} (known: {', '.join(DATASET_KINDS)})")
    robot = m.get("robot")
    if not isinstance(robot, dict) or not isinstance(robot.get("joint_names", []), list):
        raise bad("'robot' must be an object (with the joint_names list)")
    fields = m.get("fields")
    if not isinstance(fields, list) or not all(
            isinstance(f, dict) and isinstance(f.get("name"), str) and "dtype" in f
            for f in fields):
        raise bad("'fields' must be a list of {name, dtype, ...} objects")
    shards = m.get("shards")
    if not isinstance(shards, list) or not all(
            isinstance(sh, dict) and isinstance(sh.get("index"), int)
            and isinstance(sh.get("file"), str) and isinstance(sh.get("rows"), int)
            for sh in shards):
        raise bad("'shards' must be a list of {index, file, rows, ...} objects")
    if "counts" in m and not isinstance(m["counts"], dict):
        raise bad("'counts' must be an object")


class Dataset:
    """A loaded dataset. Columns are concatenated from memory-mapped shards on first access.

    Attributes:
        path: the directory.
        manifest: the parsed manifest.
        joint_names: joint order of ``q``.
        columns: field names (``q``, ``collided``, ``min_distance`` / ``points``, ``distances``).
    """

    def __init__(self, path: Path, manifest: dict[str, Any], shards: list[np.ndarray]):
        self.path = path
        self.manifest = manifest
        self._shards = shards
        self._cache: dict[str, np.ndarray] = {}
        self.joint_names: list[str] = list(manifest["robot"]["joint_names"])
        self.columns = [f["name"] for f in manifest["fields"]]

    def __len__(self) -> int:
        return sum(len(s) for s in self._shards)

    def column(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise DatasetError(
                f"dataset {self.path} ({self.manifest['kind']}) has no column {name!r}; "
                f"it has {self.columns}"
            )
        if name not in self._cache:
            parts = [np.asarray(s[name]) for s in self._shards]
            f = next(f for f in self.manifest["fields"] if f["name"] == name)
            empty = np.empty((0, *f["shape"]), dtype=f["dtype"])
            self._cache[name] = np.concatenate(parts) if parts else empty
        return self._cache[name]

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("_") or name in ("path", "manifest", "joint_names", "columns"):
            raise AttributeError(name)
        cols = self.__dict__.get("columns", [])
        if name in cols:
            return self.column(name)
        raise AttributeError(f"dataset has no attribute or column {name!r} (columns: {cols})")

    def shard_files(self) -> list[tuple[Path, int]]:
        """``(path, rows)`` of every shard, in row order (what :func:`load_dataset` opened).

        For readers that stream rows from the shards (e.g. the training's memory-mapped batch
        sampler) instead of concatenating whole columns with :meth:`column`.
        """
        return [(self.path / s["file"], int(s["rows"])) for s in self.manifest["shards"]]

    def shard_arrays(self) -> list[np.ndarray]:
        """The opened shards, in row order: read-only structured ``np.memmap`` arrays (one per
        shard file; nothing is read until rows are indexed)."""
        return list(self._shards)

    @property
    def link_names(self) -> list[str]:
        return list(self.manifest.get("link_names", []))

    def summary(self) -> dict[str, Any]:
        return dict(self.manifest.get("counts", {}))


def load_dataset(
    path: str | Path,
    *,
    verify: bool = True,
    robot: Any | None = None,
    allow_incomplete: bool = False,
) -> Dataset:
    """Open a dataset directory.

    Args:
        path: dataset directory (contains ``manifest.json``).
        verify: check every shard's SHA-256 against the manifest (reads the files once).
        robot: a :class:`~boundary_learn.robot.RobotModel`; if given, the dataset must have been
            made for it (same URDF hash and joint order; for self-collision data also the same
            checked link pairs), else :class:`RobotMismatchError`.
        allow_incomplete: open a dataset whose generation has not finished.

    Returns:
        :class:`Dataset` with columns as attributes (``ds.q``, ``ds.collided``, ...).
    """
    p = Path(path)
    m = read_manifest(p)
    if not isinstance(m["robot"].get("joint_names"), list) or any(
            not isinstance(sh.get("sha256"), str) for sh in m["shards"]):
        raise DatasetCorruptedError(f"{p / MANIFEST}: no joint names or shard checksums (the "
                                    "manifest was edited or damaged); regenerate the dataset")
    if not m.get("complete") and not allow_incomplete:
        raise DatasetError(
            f"dataset {p} is incomplete ({len(m['shards'])}/{m['n_shards']} shards); "
            "re-run the command that made it to resume"
        )
    if robot is not None:
        check_robot(m["robot"], robot.identity(), what=f"dataset {p}",
                    other=f"robot {robot.name!r}", pairs=m.get("kind") not in PAIR_FREE_KINDS)
    dtype = structured_dtype(m["fields"])
    shards: list[np.ndarray] = []
    for s in m["shards"]:
        f = p / s["file"]
        if not f.is_file():
            raise DatasetCorruptedError(f"dataset {p}: shard {s['file']} is missing")
        if verify and sha256_bytes(f.read_bytes()) != s["sha256"]:
            raise DatasetCorruptedError(
                f"dataset {p}: shard {s['file']} fails its checksum (corrupted or modified); "
                "delete it and re-run the generating command to regenerate it"
            )
        try:
            arr = np.load(f, mmap_mode="r", allow_pickle=False)
        except ValueError as e:
            raise DatasetCorruptedError(f"dataset {p}: shard {s['file']} unreadable: {e}") from None
        if arr.dtype != dtype or len(arr) != s["rows"]:
            raise DatasetCorruptedError(f"dataset {p}: shard {s['file']} has the wrong layout")
        shards.append(arr)
    rows = m.get("counts", {}).get("rows")
    if verify and m.get("complete") and rows is not None and rows != sum(len(a) for a in shards):
        raise DatasetCorruptedError(
            f"dataset {p}: the manifest says {rows} rows, its shards hold "
            f"{sum(len(a) for a in shards)} (manifest edited or damaged); re-run the generating "
            "command into a new directory"
        )
    return Dataset(p, m, shards)


def verify_counts(ds: Dataset) -> None:
    """Recompute the manifest's summary counts from the shards; raise if they differ.

    The shard checksums cover the rows but not the manifest's own numbers; this closes that gap
    (a hand-edited or tampered ``counts`` block, a shard list that does not cover ``n_shards``).
    """
    m, p = ds.manifest, ds.path
    problems: list[str] = []
    listed = sorted(int(s["index"]) for s in m["shards"])
    if m.get("complete") and listed != list(range(int(m["n_shards"]))):
        problems.append(f"shard list {listed[:5]}… does not cover n_shards = {m['n_shards']}")
    counts = m.get("counts", {})
    sampler = m.get("config", {}).get("sampler", {})
    if m["kind"] == "self_collision":
        want = summarize(np.asarray(ds.collided), np.asarray(ds.min_distance))
        if m.get("complete") and sampler.get("n") is not None and sampler["n"] != len(ds):
            problems.append(f"config n = {sampler['n']} but the shards hold {len(ds)} rows")
    elif m["kind"] == "jsdf":
        want = {
            "rows": len(ds),
            "configs": sampler.get("configs"),
            "links": len(ds.link_names),
            "distance_histogram_per_link": jsdf_histogram(np.asarray(ds.distances),
                                                          ds.link_names),
        }
        ppc = sampler.get("points_per_config")
        if m.get("complete") and ppc and sampler.get("configs") * ppc != len(ds):
            problems.append(f"config {sampler.get('configs')} × {ppc} rows but the shards hold "
                            f"{len(ds)}")
    else:
        want = dict(counts)
    diff = _diff(json.loads(json.dumps(counts)), json.loads(json.dumps(want)))
    problems += [d.replace("existing", "manifest").replace("requested", "shards") for d in diff]
    if problems:
        raise DatasetCorruptedError(
            f"dataset {p}: the manifest's counts do not match its shards ("
            + "; ".join(problems[:3]) + "); the manifest was edited or damaged — re-run the "
            "generating command into a new directory"
        )


def check_robot(
    stored: dict[str, Any], current: dict[str, Any], *, what: str, other: str | None = None,
    pairs: bool = True,
) -> None:
    """Raise :class:`RobotMismatchError` unless URDF hash, joint order and — with ``pairs``,
    when both identity blocks record one — the checked link-pair set agree.

    Args:
        stored: the robot block of the artefact checked (a manifest's or a model file's).
        current: the block it must match (``RobotModel.identity()``, another artefact's).
        what: the artefact, for the message (``"dataset DIR"``).
        other: what ``current`` describes (default: ``robot NAME``).
        pairs: compare pair sets (self-collision data and models; JSDF data does not depend on
            them). Blocks without a pair set (older model files) skip that comparison.
    """
    other = other or f"robot {current.get('name')!r}"
    if stored.get("urdf_sha256") != current.get("urdf_sha256"):
        raise RobotMismatchError(
            f"{what} was made for robot {stored.get('name')!r} (URDF sha256 "
            f"{str(stored.get('urdf_sha256'))[:12]}…), not for {current.get('name')!r} "
            f"({str(current.get('urdf_sha256'))[:12]}…)"
        )
    if list(stored.get("joint_names", [])) != list(current.get("joint_names", [])):
        raise RobotMismatchError(
            f"{what} has joint order {stored.get('joint_names')}, the robot has "
            f"{current.get('joint_names')}"
        )
    if pairs:
        msg = pair_set_mismatch(stored, current, what=what, other=other)
        if msg is not None:
            raise RobotMismatchError(msg)

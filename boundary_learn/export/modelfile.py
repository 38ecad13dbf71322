"""The model file: one ``.npz`` (no pickle) holding named float64 arrays and a JSON metadata blob.

Layout: every array under its own name, plus ``__meta__`` — the UTF-8 JSON metadata as a uint8
array. The metadata records the format version, the model kind, the architecture, the robot
identity (name, URDF sha256, joint names and limits; for self-collision models the checked link
pairs and their ``pair_set_sha256``, :mod:`boundary_learn.dataset.identity`), units, training
config and data manifest hash, metrics and the toolkit version, and the SHA-256 of every array
(``array_sha256``) and of the metadata itself without that field (``meta_sha256``).
:func:`read_model_file` recomputes all of them and refuses a file whose content does not match —
a truncated, corrupted or edited file never loads silently. Files are written atomically
(temporary file + rename).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn._version import __version__
from boundary_learn.dataset.identity import identity_for_kind
from boundary_learn.errors import BoundaryLearnError, OutputExistsError

FORMAT = "boundary_learn.model"
FORMAT_VERSION = 1
_META = "__meta__"


class ModelFileError(BoundaryLearnError):
    """A model file is missing, corrupted, tampered with, or of an unsupported version."""


def _array_digest(a: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _meta_digest(meta: dict[str, Any]) -> str:
    body = {k: v for k, v in meta.items() if k != "meta_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def write_model_file(
    path: str | Path,
    arrays: dict[str, np.ndarray],
    meta: dict[str, Any],
    *,
    overwrite: bool = True,
) -> Path:
    """Write arrays + metadata to ``path`` (``.npz``) atomically; returns the path.

    The bytes go to a temporary file in the same folder, are fsynced and renamed over ``path``
    (``os.replace``): an existing file is either kept whole or replaced whole. With
    ``overwrite=False`` an existing ``path`` is refused (:class:`OutputExistsError`).
    """
    p = Path(path)
    if not overwrite and p.exists():
        raise OutputExistsError(
            f"model file {p} already exists; pass --force to replace it, or choose another --out"
        )
    if _META in arrays:
        raise ValueError(f"array name {_META!r} is reserved")
    meta = json.loads(json.dumps(meta))  # plain JSON types only
    if isinstance(meta.get("robot"), dict):  # JSDF models do not depend on the pair set
        meta["robot"] = identity_for_kind(meta["robot"], str(meta.get("kind", "")))
    meta.update(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        toolkit_version=meta.get("toolkit_version", __version__),
        array_sha256={k: _array_digest(np.asarray(v)) for k, v in arrays.items()},
    )
    meta["meta_sha256"] = _meta_digest(meta)
    blob = np.frombuffer(json.dumps(meta, indent=1).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    payload: dict[str, np.ndarray] = {_META: blob, **{k: np.asarray(v) for k, v in arrays.items()}}
    np.savez(buf, **payload)  # type: ignore[arg-type]
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return p


def read_model_file(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read and verify a model file; returns (metadata, arrays). Never unpickles."""
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"model file not found: {p}")
    try:
        z = np.load(p, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):  # a bare .npy array
            raise ModelFileError(f"{p} holds a single array (.npy), not a boundary_learn model "
                                 "file (.npz written by `train` or `export`)")
        with z:
            data = {k: z[k] for k in z.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise ModelFileError(f"{p} is not a readable model file ({e})") from None
    if _META not in data:
        raise ModelFileError(f"{p} has no metadata: not a boundary_learn model file")
    try:
        meta = json.loads(bytes(data.pop(_META)).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelFileError(f"{p}: metadata is corrupted ({e})") from None
    if meta.get("format") != FORMAT:
        raise ModelFileError(f"{p} is not a boundary_learn model file")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            f"{p}: model format version {meta.get('format_version')} is not supported "
            f"(this toolkit reads version {FORMAT_VERSION})"
        )
    if meta.get("meta_sha256") != _meta_digest(meta):
        raise ModelFileError(f"{p}: metadata checksum mismatch (file edited or corrupted)")
    digests = meta.get("array_sha256", {})
    if set(digests) != set(data):
        raise ModelFileError(f"{p}: array list does not match the metadata (file tampered with)")
    for k, a in data.items():
        if _array_digest(a) != digests[k]:
            raise ModelFileError(f"{p}: array {k!r} fails its checksum (corrupted or edited)")
    return meta, data

"""Training rows streamed from a dataset's memory-mapped shards (no whole-column copies).

:class:`ShardedRows` reads a dataset's memory-mapped shard files (read-only) and gathers
arbitrary global rows — a batch of a random permutation that spans all shards — into small numpy
arrays, one batch at a time. Pages of a file mapping that the process has touched count towards
its resident set (RSS) until they are unmapped, and one fault maps far more than the 4 KiB page
it needs (the kernel's fault-around and large page-cache folios: measured, one batch of 4096
random rows of a 5 M-row set mapped the whole 310 MB file). So right after gathering a batch's
rows from a shard, that shard's mapping is told to drop its pages (``madvise(MADV_DONTNEED)``;
the data stays in the kernel's page cache, the next access re-faults it cheaply). Peak RSS from
the data is therefore bounded by one shard's file, not by the dataset's size.

:class:`SCABatches` is the training loop's batch source for the SCA trainer: it turns a tensor of
positions in the training split into the same float32/long tensors the in-memory path made by
indexing whole-column tensors, so both paths give bit-identical batches.
"""

from __future__ import annotations

import mmap
from collections.abc import Iterator, Sequence

import numpy as np
import torch

from boundary_learn.dataset.store import Dataset


def _mapping(arr: np.ndarray) -> mmap.mmap | None:
    """The ``mmap`` behind a shard opened with ``np.load(mmap_mode="r")`` (None if not mapped)."""
    while arr is not None and not isinstance(arr, np.memmap):
        arr = arr.base  # type: ignore[assignment]
    mm = getattr(arr, "_mmap", None)
    return mm if isinstance(mm, mmap.mmap) else None


class ShardedRows:
    """Random row access across the shards of a dataset, through its read-only memory maps
    (the ones :func:`~boundary_learn.dataset.load_dataset` opened: no further file handles).

    Args:
        ds: an opened dataset (:func:`~boundary_learn.dataset.load_dataset`).
        n_rows: use only the first ``n_rows`` rows (None: all).
        release: drop a shard's mapped pages from the resident set right after each gather
            from it (default; False keeps them mapped, as a plain ``np.load(mmap_mode="r")``).
    """

    def __init__(self, ds: Dataset, n_rows: int | None = None, release: bool = True) -> None:
        self._arrays = ds.shard_arrays()
        self._maps = [_mapping(a) for a in self._arrays]
        rows = [len(a) for a in self._arrays]
        self.offsets = np.concatenate([[0], np.cumsum(rows, dtype=np.int64)])
        total = int(self.offsets[-1])
        self.n = total if n_rows is None else min(int(n_rows), total)
        self.release_pages = bool(release) and hasattr(mmap, "MADV_DONTNEED")
        self.releases = 0
        self.fields = {f["name"]: f for f in ds.manifest["fields"]}

    def __len__(self) -> int:
        return self.n

    def _release(self, k: int) -> None:
        """Drop shard ``k``'s mapped pages from this process's resident set (data stays cached)."""
        mm = self._maps[k]
        if self.release_pages and mm is not None:
            mm.madvise(mmap.MADV_DONTNEED)
            self.releases += 1

    def gather(self, idx: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
        """Rows ``idx`` (global row numbers < ``len(self)``, any order, repeats allowed) of the
        columns ``names``, as fresh arrays in the order of ``idx`` (dtype and per-row shape as
        stored: e.g. ``q`` (B, dof) float64 rad)."""
        idx = np.asarray(idx, dtype=np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= self.n):
            raise IndexError(f"row index out of range [0, {self.n})")
        order = np.argsort(idx, kind="stable")
        sidx = idx[order]
        bounds = np.searchsorted(sidx, self.offsets)
        out = {n: np.empty((len(idx), *self.fields[n]["shape"]), dtype=self.fields[n]["dtype"])
               for n in names}
        for k, arr in enumerate(self._arrays):
            a, b = int(bounds[k]), int(bounds[k + 1])
            if a == b:
                continue
            local = sidx[a:b] - self.offsets[k]
            for n in names:
                out[n][order[a:b]] = arr[n][local]
            self._release(k)
        return out

    def chunks(self, names: Sequence[str], chunk: int = 65536,
               rows: np.ndarray | None = None) -> Iterator[dict[str, np.ndarray]]:
        """Columns ``names`` in consecutive chunks of at most ``chunk`` rows: of all rows in
        order, or of the global row numbers ``rows`` in the given order."""
        n = self.n if rows is None else len(rows)
        for s in range(0, n, chunk):
            if rows is None:
                yield self.gather(np.arange(s, min(s + chunk, n)), names)
            else:
                yield self.gather(rows[s : s + chunk], names)


class SCABatches:
    """Batch source of the SCA trainer: training-split positions → ``(q, target)`` tensors.

    Args:
        rows: the dataset's rows.
        index: (N,) global row numbers of the training split, in the order the in-memory path
            stacked them.
        form: ``"classification"`` (target: long labels 1 = collided) or ``"distance"``
            (target: float32 signed min distance clipped to ±``clip`` and divided by it).
        clip: distance clip (m).
        device: where the batch tensors are created.

    ``batch(pos)`` for a (B,) int64 CPU tensor of positions into ``index`` returns ``q`` (B, dof)
    float32 (rad) and the target (B,), exactly the values of the old ``tensor[index][pos]``.
    """

    def __init__(self, rows: ShardedRows, index: np.ndarray, form: str, clip: float,
                 device: torch.device) -> None:
        self.rows, self.index, self.form = rows, np.asarray(index), form
        self.clip, self.device = float(clip), device
        self.n_rows = len(self.index)

    def batch(self, pos: torch.Tensor) -> tuple[torch.Tensor, ...]:
        g = self.index[pos.cpu().numpy()]
        if self.form == "classification":
            c = self.rows.gather(g, ("q", "collided"))
            tgt = torch.tensor(np.asarray(c["collided"], dtype=bool), dtype=torch.long,
                               device=self.device)
        else:
            c = self.rows.gather(g, ("q", "min_distance"))
            d = np.asarray(c["min_distance"], dtype=np.float64)
            tgt = torch.tensor(np.clip(d, -self.clip, self.clip) / self.clip,
                               dtype=torch.float32, device=self.device)
        q = torch.tensor(np.asarray(c["q"], dtype=np.float64), dtype=torch.float32,
                         device=self.device)
        return q, tgt


def epoch_order(n: int, seed: int, epoch: int) -> torch.Tensor:
    """The training loop's permutation of ``n`` positions in ``epoch`` (seeded by
    ``seed * 100_003 + epoch`` only, so a resumed run repeats it)."""
    gen = torch.Generator().manual_seed(seed * 100_003 + epoch)
    return torch.randperm(n, generator=gen)


__all__ = ["SCABatches", "ShardedRows", "epoch_order"]

"""Run deterministic shard jobs in worker processes and hand results back in completion order.

A job is a top-level function ``fn(context, index) -> dict[str, np.ndarray]`` where ``context``
is built once per worker by ``init(*init_args)`` (e.g. a robot model and its FCL labeler) and
``index`` names the shard. Workers are forked where the platform allows it (fast start, works
from notebooks and ``python -``; the jobs use numpy and FCL only, never torch's thread pool) and
spawned elsewhere; each sets one BLAS thread, so W workers use W cores.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

_CONTEXT: Any = None


def _single_thread_env() -> None:
    for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(v, "1")


def _worker_init(init: Callable[..., Any], init_args: tuple[Any, ...]) -> None:
    global _CONTEXT
    _single_thread_env()
    _CONTEXT = init(*init_args)


def _worker_run(fn: Callable[[Any, int], Any], index: int) -> tuple[int, Any]:
    return index, fn(_CONTEXT, index)


def run_shards(
    fn: Callable[[Any, int], Any],
    indices: list[int],
    *,
    init: Callable[..., Any],
    init_args: tuple[Any, ...],
    workers: int = 1,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, fn(context, index))`` for every index, as they complete.

    With ``workers <= 1`` runs in this process (no pickling, easiest to debug). On an exception
    or KeyboardInterrupt in the consumer, pending jobs are cancelled and workers stopped.
    """
    if not indices:
        return
    if workers <= 1:
        ctx = init(*init_args)
        for i in indices:
            yield i, fn(ctx, i)
        return
    ex = ProcessPoolExecutor(
        max_workers=min(workers, len(indices)),
        mp_context=mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn"),
        initializer=_worker_init,
        initargs=(init, init_args),
    )
    try:
        queue = list(indices)
        running: set[Future[tuple[int, Any]]] = set()
        # Keep a bounded number of jobs in flight so results stream back in index order-ish.
        depth = 2 * workers
        while queue or running:
            while queue and len(running) < depth:
                running.add(ex.submit(_worker_run, fn, queue.pop(0)))
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for f in sorted(finished, key=lambda f: f.result()[0]):
                yield f.result()
    finally:
        ex.shutdown(wait=False, cancel_futures=True)
        for p in list((getattr(ex, "_processes", None) or {}).values()):
            if p.is_alive():
                p.terminate()

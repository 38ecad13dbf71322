"""Run deterministic shard jobs in worker processes and hand results back in completion order.

A job is a top-level function ``fn(context, index) -> dict[str, np.ndarray]`` where ``context``
is built once per worker by ``init(*init_args)`` (e.g. a robot model and its FCL labeler) and
``index`` names the shard. Workers are forked where the platform allows it (fast start, works
from notebooks and ``python -``; the jobs use numpy and FCL only, never torch's thread pool) and
spawned elsewhere; each sets one BLAS thread, so W workers use W cores.

Faults: an exception raised while a worker builds its context (e.g. a mesh that is not
watertight) is kept and re-raised by that worker's first job, so it reaches the caller as itself
(not as a ``BrokenProcessPool``); a worker that dies (killed, out of memory) raises
:class:`~boundary_learn.errors.WorkerError`. Workers die with their parent: on Linux each asks
the kernel for ``SIGKILL`` when the parent exits (``prctl(PR_SET_PDEATHSIG)``), elsewhere a
watchdog thread exits the worker once its parent is gone — a ``kill -9`` of the sampler leaves no
orphans behind.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from boundary_learn.errors import WorkerError

_CONTEXT: Any = None
_INIT_ERROR: BaseException | None = None
PR_SET_PDEATHSIG = 1


def usable_cores() -> int:
    """Cores this process may run on (affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _die_with_parent(parent_pid: int) -> None:
    """Make this (worker) process end when ``parent_pid`` does."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0:
                if os.getppid() != parent_pid:  # parent already gone before prctl took effect
                    os._exit(1)
                return
        except (OSError, AttributeError):  # pragma: no cover - fall back to the watchdog
            pass

    def watch() -> None:  # pragma: no cover - non-Linux
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(1.0)

    threading.Thread(target=watch, daemon=True, name="parent-watchdog").start()


def _single_thread_env() -> None:
    for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(v, "1")
    # A forked worker inherits BLAS pools already sized by the parent (the variables above only
    # reach libraries loaded later): size them to one thread now, so W workers use W cores.
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        return
    threadpool_limits(1)


def _worker_init(
    init: Callable[..., Any], init_args: tuple[Any, ...], parent_pid: int | None = None
) -> None:
    global _CONTEXT, _INIT_ERROR
    if parent_pid is not None:
        _die_with_parent(parent_pid)
    _single_thread_env()
    try:
        _CONTEXT = init(*init_args)
    except Exception as e:  # re-raised by the first job: reaches the caller as itself
        _INIT_ERROR = e


def _worker_run(fn: Callable[[Any, int], Any], index: int) -> tuple[int, Any]:
    if _INIT_ERROR is not None:
        raise _INIT_ERROR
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
    ``workers`` above the usable cores is capped (with a warning): more processes than cores
    only add memory and context switches.
    """
    if not indices:
        return
    cores = usable_cores()
    if workers > cores:
        warnings.warn(f"workers={workers} capped at the {cores} usable cores", stacklevel=2)
        workers = cores
    if workers <= 1:
        ctx = init(*init_args)
        for i in indices:
            yield i, fn(ctx, i)
        return
    ex = ProcessPoolExecutor(
        max_workers=min(workers, len(indices)),
        mp_context=mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn"),
        initializer=_worker_init,
        initargs=(init, init_args, os.getpid()),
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
            try:
                results = sorted((f.result() for f in finished), key=lambda r: r[0])
            except BrokenProcessPool:
                raise WorkerError(
                    "a worker process died before returning its shard (killed, or out of "
                    "memory?); finished shards are kept: re-run the same command to resume "
                    "(with fewer --workers if memory is short)"
                ) from None
            yield from results
    finally:
        ex.shutdown(wait=False, cancel_futures=True)
        for p in list((getattr(ex, "_processes", None) or {}).values()):
            if p.is_alive():
                p.terminate()

"""Where shard jobs run: this machine's process pool (``local``) or a Ray cluster (``ray``).

One entry point, :func:`map_shards`, with the contract of
:func:`boundary_learn.sampling.parallel.run_shards`: a job is a top-level function
``fn(context, index)`` whose context is built by ``init(*init_args)`` once per worker process,
and the caller receives ``(index, result)`` pairs as they complete. Any stage whose work is a pure
function of (configuration, seed, index) can run on either backend with the same results::

    from boundary_learn.sampling.backends import map_shards

    for i, cols in map_shards(generate_shard, pending, init=make_context, init_args=(spec, cfg),
                              workers=2, backend="ray", address=None):
        writer.write_shard(i, cols)       # the caller (driver) writes, atomically, as they come

Backends:

``local``
    :func:`~boundary_learn.sampling.parallel.run_shards` — a fork/spawn process pool of
    ``workers`` processes (in-process with one worker).
``ray``
    Every index is one Ray task (``num_cpus=1``). ``address=None`` starts a private local Ray
    with ``num_cpus=workers`` (and shuts it down afterwards); ``"auto"``, ``"HOST:PORT"`` or
    ``"ray://HOST:10001"`` connect to a running cluster (``ray start --head``), whose CPUs then
    set the parallelism. An already initialised Ray (``ray.init()`` by the caller) is used as
    it is and left running. ``init_args`` are put into the object store once; each Ray worker
    process builds the context on its first task of a call and reuses it for the rest of that
    call. At most ``2 × slots`` tasks are in flight, so the driver's memory stays flat however
    many shards there are.

Faults are the same for both: an exception raised by a job (or while its worker built the
context, e.g. :class:`~boundary_learn.geometry.MeshNotWatertightError`) reaches the caller as
itself — the CLI prints it as its usual one line — and a worker that dies (killed, out of
memory, node lost) raises :class:`~boundary_learn.errors.WorkerError`. Ray is imported only when
``backend="ray"`` is chosen; without it :class:`RayUnavailableError` says
``pip install boundary-learn[ray]``.
"""

from __future__ import annotations

import logging
import os
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

from boundary_learn.errors import ConfigError, WorkerError
from boundary_learn.sampling.parallel import _single_thread_env, run_shards, usable_cores

Backend = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = ("local", "ray")
RAY_INSTALL_HINT = "pip install boundary-learn[ray]"
_SINGLE_THREAD = {v: "1" for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}


class RayUnavailableError(ConfigError):
    """``--backend ray`` was chosen but Ray is not installed."""


def validate_backend(backend: str, address: str | None = None) -> Backend:
    """``backend`` if it is one of :data:`BACKENDS` (and ``address`` fits it), else ConfigError."""
    if backend not in BACKENDS:
        raise ConfigError(f"--backend must be local or ray, got {backend!r}")
    if address is not None and backend != "ray":
        raise ConfigError(
            f"--ray-address {address!r} needs --backend ray (the local backend uses this "
            "machine's process pool)"
        )
    if address is not None and not address.strip():
        raise ConfigError("--ray-address is empty: give auto, HOST:PORT or ray://HOST:PORT")
    return backend  # type: ignore[return-value]


def import_ray() -> Any:
    """The ``ray`` module, or :class:`RayUnavailableError` naming the extra to install."""
    try:
        import ray
    except ImportError as e:
        raise RayUnavailableError(
            f"--backend ray needs Ray, which is not installed ({e}); install the extra: "
            f"{RAY_INSTALL_HINT} (or choose --backend local)"
        ) from None
    return ray


def check_backend(backend: str, address: str | None = None) -> Backend:
    """Validate the options and, for ``ray``, that Ray imports (before any work starts)."""
    b = validate_backend(backend, address)
    if b == "ray":
        import_ray()
        if address is not None:
            check_ray_address(address)
    return b


#: Seconds to wait for a Ray head's port before giving up (``ray.init`` itself retries for
#: minutes against an address where nothing listens).
RAY_CONNECT_TIMEOUT_S = 5.0


def check_ray_address(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Fail fast (one-line :class:`ConfigError`) when nothing answers at a ``HOST:PORT`` or
    ``ray://HOST:PORT`` address within ``timeout_s``; ``auto`` is left to Ray (it reads the
    address of a cluster started on this node)."""
    import socket

    a = address.strip()
    if a == "auto" or a == "local":
        return
    hostport = a.removeprefix("ray://")
    host, sep, port_s = hostport.rpartition(":")
    if not sep or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise ConfigError(f"--ray-address {address!r} is not auto, HOST:PORT or "
                          "ray://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port_s)), timeout=timeout_s):
            pass
    except OSError as e:
        why = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        raise ConfigError(
            f"could not reach the Ray cluster at --ray-address {address}: {why} (after at most "
            f"{timeout_s:g} s); start the head with `ray start --head`, check the address and "
            "port, or leave --ray-address out for a local Ray") from None


@dataclass
class RaySession:
    """What :func:`ray_session` connected to.

    Attributes:
        started: this process started the (local) Ray instance and shuts it down afterwards.
        slots: CPUs of the cluster (the number of tasks that run at once).
        startup_seconds: time of ``ray.init`` (0 when Ray was already initialised).
        address: the address given (None: a private local instance).
    """

    started: bool
    slots: int
    startup_seconds: float
    address: str | None


@contextmanager
def ray_session(workers: int = 1, address: str | None = None) -> Iterator[RaySession]:
    """Connect to Ray for the duration of the ``with`` block (see the module docstring)."""
    ray = import_ray()
    started = False
    t0 = time.perf_counter()
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "logging_level": logging.WARNING,
            "runtime_env": {"env_vars": dict(_SINGLE_THREAD)},
        }
        if address is None:
            cores = usable_cores()
            if workers > cores:
                warnings.warn(f"workers={workers} capped at the {cores} usable cores",
                              stacklevel=3)
            kwargs.update(address="local", num_cpus=max(1, min(int(workers), cores)))
        else:
            check_ray_address(address)
            kwargs.update(address=address)
        try:
            ray.init(**kwargs)
        except Exception as e:  # ConnectionError, ValueError, a missing ray[client], ...
            where = f"the Ray cluster at --ray-address {address}" if address else "a local Ray"
            raise ConfigError(
                f"could not start or reach {where}: {type(e).__name__}: {e} (start the head "
                "with `ray start --head`, use --ray-address auto on one of its nodes, or leave "
                "--ray-address out for a local Ray)"
            ) from None
        started = True
    startup = time.perf_counter() - t0 if started else 0.0
    try:
        cpus = ray.cluster_resources().get("CPU", workers)
        yield RaySession(started, max(1, int(cpus)), startup, address)
    finally:
        if started:
            ray.shutdown()


def check_same_robot(robot: Any, expected: dict[str, Any] | None) -> None:
    """In a worker: raise unless its robot files and allowed pairs hash like the driver's
    (``expected`` is the driver's ``robot.identity()``; None skips the check). On a cluster
    every node loads the URDF/SRDF from its own disk; a different version would silently change
    the labels."""
    if expected is None:
        return
    got = robot.identity()
    # the pair set too: the intake's automatic disabling depends on the meshes and the toolkit
    # version, so the same URDF/SRDF could still give a worker other allowed pairs
    for k in ("urdf_sha256", "srdf_sha256", "pair_set_sha256"):
        if k in expected and got.get(k) != expected.get(k):
            import socket

            from boundary_learn.errors import RobotMismatchError

            raise RobotMismatchError(
                f"worker on {socket.gethostname()} loads robot files that differ from the "
                f"driver's ({k} {str(got.get(k))[:12]}… vs {str(expected.get(k))[:12]}…): every "
                "node needs the same boundary_learn installation and robot assets"
            )


# ------------------------------------------------------------------------------ Ray worker side
_RAY_CONTEXT: dict[str, Any] = {"key": None, "ctx": None, "err": None}


class _RemoteTraceback(Exception):
    """The worker's traceback text, attached as ``__cause__`` of a re-raised job exception
    (as :mod:`concurrent.futures` does; the CLI's error unwrapping stops at this name)."""

    def __init__(self, tb: str) -> None:
        super().__init__(tb)
        self.tb = tb

    def __str__(self) -> str:
        return self.tb


def _ray_job(key: str, init: Callable[..., Any], init_args: tuple[Any, ...],
             fn: Callable[[Any, int], Any], index: int) -> Any:
    """Body of one Ray task: build (or reuse) this worker's context, run ``fn``."""
    if _RAY_CONTEXT["key"] != key:
        _single_thread_env()
        _RAY_CONTEXT.update(key=None, ctx=None, err=None)
        try:
            _RAY_CONTEXT["ctx"] = init(*init_args)
        except Exception as e:  # re-raised by every job of this call: reaches the caller as itself
            _RAY_CONTEXT["err"] = e
        _RAY_CONTEXT["key"] = key
    if _RAY_CONTEXT["err"] is not None:
        raise _RAY_CONTEXT["err"]
    return fn(_RAY_CONTEXT["ctx"], index)


def _ray_failure(e: BaseException, index: int) -> Exception:
    """The user error for a Ray-side failure of shard ``index`` (not an exception of the job)."""
    first = (str(e).strip().splitlines() or [""])[0]
    if "No module named" in str(e):
        return ConfigError(
            f"a Ray worker could not load the job of shard {index} ({first}): every node of the "
            "cluster needs the same boundary_learn installation (pip install "
            "boundary-learn[ray]) and robot assets as the driver"
        )
    return WorkerError(
        f"a Ray worker died before returning shard {index} ({type(e).__name__}: killed, out of "
        "memory, or a node lost?); finished shards are kept: re-run the same command to resume "
        "(with fewer --workers if memory is short)"
    )


def _run_ray(
    fn: Callable[[Any, int], Any],
    indices: Sequence[int],
    *,
    init: Callable[..., Any],
    init_args: tuple[Any, ...],
    workers: int,
    address: str | None,
    max_in_flight: int | None,
) -> Iterator[tuple[int, Any]]:
    ray = import_ray()
    from ray import exceptions as rex

    with ray_session(workers, address) as session:
        remote = ray.remote(num_cpus=1)(_ray_job)
        key = uuid.uuid4().hex
        args_ref = ray.put(init_args)
        depth = max_in_flight or 2 * session.slots
        queue = list(indices)
        running: dict[Any, int] = {}
        try:
            while queue or running:
                while queue and len(running) < depth:
                    i = queue.pop(0)
                    running[remote.remote(key, init, args_ref, fn, i)] = i
                done, _ = ray.wait(list(running), num_returns=1)
                for ref in sorted(done, key=lambda r: running[r]):
                    i = running.pop(ref)
                    try:
                        result = ray.get(ref)
                    except rex.RayTaskError as e:
                        cause = getattr(e, "cause", None)
                        if isinstance(cause, rex.RayError):
                            raise _ray_failure(cause, i) from None
                        if isinstance(cause, Exception):
                            raise cause from _RemoteTraceback(str(e))
                        raise
                    except (rex.RayError, ConnectionError) as e:
                        raise _ray_failure(e, i) from None
                    del ref
                    yield i, result
        finally:
            for ref in running:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # pragma: no cover - cancelling is best effort
                    pass


def map_shards(
    fn: Callable[[Any, int], Any],
    indices: Sequence[int],
    *,
    init: Callable[..., Any],
    init_args: tuple[Any, ...] = (),
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    max_in_flight: int | None = None,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, fn(context, index))`` for every index, as they complete.

    Args:
        fn: top-level job function ``fn(context, index)`` (picklable by reference).
        indices: the shard indices to run.
        init: top-level function building a worker's context from ``init_args``.
        init_args: its arguments (picklable; sent to each worker once).
        workers: local processes; for ``ray`` without ``address``, the local Ray's CPUs.
        backend: ``"local"`` or ``"ray"``.
        address: Ray only: cluster address (``None`` starts a private local Ray).
        max_in_flight: Ray only: tasks submitted but not yet consumed (default 2 × CPUs).

    Results are identical for both backends (the job decides them); only their order of arrival
    may differ. Errors: see the module docstring.
    """
    b = validate_backend(backend, address)
    if not indices:
        return iter(())
    if b == "local":
        return run_shards(fn, list(indices), init=init, init_args=init_args, workers=workers)
    import_ray()  # fail here, not at the first next()
    return _run_ray(fn, indices, init=init, init_args=init_args, workers=workers,
                    address=address, max_in_flight=max_in_flight)

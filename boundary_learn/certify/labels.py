"""Exact ground-truth labels of configurations: mesh-BVH collision + convex signed distance.

Ground truth is exact geometry (python-fcl), never a learned model. :class:`ExactLabeler` wraps
the two :class:`~boundary_learn.sampling.SelfCollisionLabeler` modes of a robot; any callable
``labeler(q) -> ExactLabels | (collided, distance)`` can stand in for it (analytic toys in tests),
optionally with a cheaper ``labeler.collided(q)``.
"""

from __future__ import annotations

import atexit
import contextlib
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class ExactLabels:
    """Labels of B configurations.

    Attributes:
        collided: (B,) bool — any allowed pair's collision meshes intersect (BVH).
        distance: (B,) float — signed minimum distance over the allowed pairs between convex
            hulls of the link geometry, metres (negative = penetration depth).
    """

    collided: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        return int(self.collided.shape[0])


@dataclass
class _WorkerCtx:
    labeler: ExactLabeler
    q: np.ndarray
    chunk: int
    distance: bool


def _worker_init(spec: Any, disabled: dict[Any, Any], q: np.ndarray, chunk: int,
                 distance: bool) -> _WorkerCtx:
    from boundary_learn.robot.model import RobotModel

    robot = RobotModel(spec)
    robot.disabled_pairs = dict(disabled)
    return _WorkerCtx(ExactLabeler(robot), q, chunk, distance)


def _worker_job(ctx: _WorkerCtx, index: int) -> dict[str, np.ndarray]:
    q = ctx.q[index * ctx.chunk : (index + 1) * ctx.chunk]
    col = ctx.labeler.collided(q)
    if not ctx.distance:
        return {"collided": col}
    return {"collided": col, "distance": ctx.labeler.distance(q)}


class ExactLabeler:
    """Exact labels of a robot's configurations (see :class:`ExactLabels`).

    Args:
        robot: a :class:`~boundary_learn.robot.RobotModel`.
        workers: processes for large batches (local backend), or the local Ray's CPUs.
        chunk: configurations per worker job.
        backend: ``"local"`` (process pool) or ``"ray"`` (Ray tasks, via
            :func:`boundary_learn.sampling.backends.map_shards`; the labels are the same).
        address: Ray cluster address (``None``: a private local Ray with ``workers`` CPUs).
    """

    def __init__(self, robot: Any, *, workers: int = 1, chunk: int = 2000,
                 backend: str = "local", address: str | None = None) -> None:
        from boundary_learn.sampling.backends import validate_backend
        from boundary_learn.sampling.labeler import SelfCollisionLabeler

        self.robot = robot
        self.workers = max(1, int(workers))
        self.chunk = max(1, int(chunk))
        self.backend = validate_backend(backend, address)
        self.address = address
        self._ray: contextlib.ExitStack | None = None
        self._mesh = SelfCollisionLabeler(robot, "mesh")
        self._convex = SelfCollisionLabeler(robot, "convex")

    def _parallel(self, q: np.ndarray, distance: bool) -> dict[str, np.ndarray] | None:
        remote = self.backend == "ray"
        if len(q) == 0:
            return None
        # A named cluster (address) labels every batch, whatever its size: never silently on
        # this machine. Locally (pool or a private Ray) small batches stay in-process.
        if not (remote and self.address is not None) and (
                (self.workers <= 1 and not remote) or len(q) < 2 * self.chunk):
            return None
        from boundary_learn.sampling.backends import map_shards

        if remote and self._ray is None:
            self._connect_ray()
        n_jobs = -(-len(q) // self.chunk)
        parts: dict[int, dict[str, np.ndarray]] = {}
        for i, res in map_shards(
            _worker_job, list(range(n_jobs)), init=_worker_init,
            init_args=(self.robot.spec, dict(self.robot.disabled_pairs), q, self.chunk,
                       distance),
            workers=self.workers, backend=self.backend, address=self.address,
        ):
            parts[i] = res
        keys = parts[0].keys()
        return {k: np.concatenate([parts[i][k] for i in range(n_jobs)]) for k in keys}

    def _connect_ray(self) -> None:
        """Connect once (Ray's start-up takes seconds): the session stays open until
        :meth:`close` or interpreter exit, so every labelling batch reuses it."""
        from boundary_learn.sampling.backends import ray_session

        stack = contextlib.ExitStack()
        stack.enter_context(ray_session(self.workers, self.address))
        self._ray = stack
        atexit.register(self.close)

    def close(self) -> None:
        """Leave the Ray session this labeler opened (a private local Ray is shut down)."""
        if self._ray is not None:
            stack, self._ray = self._ray, None
            stack.close()

    def collided(self, q: np.ndarray) -> np.ndarray:
        """(B,) bool mesh-BVH collision labels."""
        q = np.asarray(q, dtype=np.float64)
        if len(q) == 0:
            return np.zeros(0, dtype=bool)
        par = self._parallel(q, distance=False)
        return par["collided"] if par is not None else self._mesh.collided(q)

    def distance(self, q: np.ndarray) -> np.ndarray:
        """(B,) signed minimum distance over the allowed pairs (convex hulls), metres."""
        q = np.asarray(q, dtype=np.float64)
        if len(q) == 0:
            return np.zeros(0)
        return np.asarray(self._convex.min_distance(q), dtype=np.float64)

    def __call__(self, q: np.ndarray) -> ExactLabels:
        q = np.asarray(q, dtype=np.float64)
        if len(q) == 0:
            return ExactLabels(np.zeros(0, dtype=bool), np.zeros(0))
        par = self._parallel(q, distance=True)
        if par is not None:
            return ExactLabels(par["collided"], par["distance"])
        return ExactLabels(self._mesh.collided(q), self.distance(q))


class _CallableLabeler:
    """Adapter: a user callable returning ExactLabels or (collided, distance)."""

    def __init__(self, fn: Any) -> None:
        self.fn = fn

    def __call__(self, q: np.ndarray) -> ExactLabels:
        out = self.fn(np.asarray(q, dtype=np.float64))
        if isinstance(out, ExactLabels):
            return out
        col, dist = out
        return ExactLabels(np.asarray(col, dtype=bool).reshape(len(q)),
                           np.asarray(dist, dtype=np.float64).reshape(len(q)))

    def collided(self, q: np.ndarray) -> np.ndarray:
        f = getattr(self.fn, "collided", None)
        if callable(f):
            return np.asarray(f(np.asarray(q, dtype=np.float64)), dtype=bool).reshape(len(q))
        return self(q).collided


def as_labeler(robot_or_labeler: Any, *, workers: int = 1, backend: str = "local",
               address: str | None = None) -> Any:
    """Labeler (``__call__(q) -> ExactLabels``, ``collided(q)``) from a robot or a callable
    (``backend``/``address``: where a robot's large batches are labelled, see
    :class:`ExactLabeler`)."""
    if isinstance(robot_or_labeler, (ExactLabeler, _CallableLabeler)):
        return robot_or_labeler
    if hasattr(robot_or_labeler, "urdf_sha256") and hasattr(robot_or_labeler, "geometry"):
        return ExactLabeler(robot_or_labeler, workers=workers, backend=backend,
                            address=address)
    if callable(robot_or_labeler):
        return _CallableLabeler(robot_or_labeler)
    raise TypeError(f"expected a RobotModel or a labeler callable, got {type(robot_or_labeler)}")


def label_exact(robot_or_labeler: Any, q: np.ndarray, *, workers: int = 1,
                backend: str = "local", address: str | None = None) -> ExactLabels:
    """Exact labels of ``q`` (B, n) rad: mesh-BVH ``collided`` and convex signed ``distance`` (m).

    ``robot_or_labeler``: a RobotModel (labelled with python-fcl, ``workers`` processes for large
    batches, or Ray tasks with ``backend="ray"``) or a callable
    ``q -> ExactLabels | (collided, distance)``.
    """
    return as_labeler(robot_or_labeler, workers=workers, backend=backend,
                      address=address)(np.atleast_2d(q))

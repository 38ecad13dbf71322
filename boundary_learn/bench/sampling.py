"""``bench sampling``: self-collision labelling throughput, ours vs naive python-fcl vs coal.

Measured in one run on the same uniform configurations:

(a) ``naive_fcl`` — a Python loop that, per configuration, builds fresh FCL objects with fresh
    transforms for every allowed pair and calls ``fcl.collide`` (FK is given to it for free,
    batched, so only the collision part is compared);
(b) ``ours`` — :class:`~boundary_learn.sampling.SelfCollisionLabeler` (batched FK, OBB pre-filter,
    reused FCL objects) in ``workers`` processes (pool start-up excluded, as for (c));
    ``ours_1proc`` is the same in one process;
(c) ``coal`` — Pinocchio + coal ``computeCollisionsInParallel`` with ``workers`` threads on the
    same meshes (the reference peer; C++ end to end).

The same for signed minimum distances on convex hulls: naive loop over all pairs with
``fcl.distance``, ours (branch and bound over pairs), coal ``computeDistances`` (one thread).
"""

from __future__ import annotations

import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import fcl
import numpy as np

from boundary_learn.geometry.fcl_shapes import fcl_bvh, fcl_convex
from boundary_learn.robot.model import RobotModel, RobotSpec
from boundary_learn.sampling.labeler import SelfCollisionLabeler

_LAB: dict[str, SelfCollisionLabeler] = {}


def _init(spec: RobotSpec) -> None:
    import os

    os.environ["OMP_NUM_THREADS"] = "1"
    robot = RobotModel(spec)
    _LAB["mesh"] = SelfCollisionLabeler(robot, "mesh")
    _LAB["convex"] = SelfCollisionLabeler(robot, "convex")


def _collided(q: np.ndarray) -> np.ndarray:
    return _LAB["mesh"].collided(q)


def _distance(q: np.ndarray) -> np.ndarray:
    return _LAB["convex"].min_distance(q)


def _noop(_: int) -> int:
    return 0


def naive_collided(robot: RobotModel, poses: np.ndarray) -> np.ndarray:
    """Baseline (a): fresh FCL objects per pair and configuration."""
    links = robot.collision_links
    geoms = [fcl_bvh(robot.geometry[n].mesh) for n in links]
    li = {n: i for i, n in enumerate(links)}
    pairs = [(li[a], li[b]) for a, b in robot.allowed_pairs]
    out = np.zeros(len(poses), dtype=bool)
    for k in range(len(poses)):
        for a, b in pairs:
            ta, tb = poses[k, a], poses[k, b]
            oa = fcl.CollisionObject(geoms[a], fcl.Transform(ta[:3, :3], ta[:3, 3]))
            ob = fcl.CollisionObject(geoms[b], fcl.Transform(tb[:3, :3], tb[:3, 3]))
            if fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()) > 0:
                out[k] = True
    return out


def naive_min_distance(robot: RobotModel, poses: np.ndarray) -> np.ndarray:
    """Baseline: fresh convex FCL objects, ``fcl.distance`` on every allowed pair (signed)."""
    links = robot.collision_links
    geoms = [[fcl_convex(p) for p in robot.geometry[n].pieces] for n in links]
    li = {n: i for i, n in enumerate(links)}
    pairs = [(li[a], li[b]) for a, b in robot.allowed_pairs]
    req = fcl.DistanceRequest(enable_signed_distance=True)
    out = np.full(len(poses), np.inf)
    for k in range(len(poses)):
        for a, b in pairs:
            ta, tb = poses[k, a], poses[k, b]
            for ga in geoms[a]:
                for gb in geoms[b]:
                    oa = fcl.CollisionObject(ga, fcl.Transform(ta[:3, :3], ta[:3, 3]))
                    ob = fcl.CollisionObject(gb, fcl.Transform(tb[:3, :3], tb[:3, 3]))
                    d = fcl.distance(oa, ob, req, fcl.DistanceResult())
                    out[k] = min(out[k], d)
    return out


def _timed(fn: Any, *args: Any) -> tuple[Any, float]:
    t = time.perf_counter()
    r = fn(*args)
    return r, time.perf_counter() - t


def run(
    robot: RobotModel,
    *,
    n: int = 20_000,
    n_naive: int = 2_000,
    n_distance: int = 4_000,
    n_distance_naive: int = 300,
    workers: int = 2,
    seed: int = 0,
) -> dict[str, Any]:
    """Run the benchmark; return throughputs (configurations/s), ratios and agreement."""
    from boundary_learn.robot.pinocchio_model import (
        build_pinocchio,
        pinocchio_min_distance,
    )

    rng = np.random.default_rng(seed)
    q = robot.sample_uniform(rng, n)
    lab = SelfCollisionLabeler(robot, "mesh")
    poses = lab.poses(q)
    res: dict[str, Any] = {"robot": robot.name, "configs": n, "workers": workers}

    naive, t_naive = _timed(naive_collided, robot, poses[:n_naive])
    ours1, t_ours1 = _timed(lab.collided, q)
    chunks = np.array_split(q, 8 * workers)
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init,
                             initargs=(robot.spec,)) as ex:
        list(ex.map(_noop, range(workers)))  # start workers before timing
        t = time.perf_counter()
        ours = np.concatenate(list(ex.map(_collided, chunks)))
        t_ours = time.perf_counter() - t
        qd = q[:n_distance]
        t = time.perf_counter()
        dist_ours = np.concatenate(list(ex.map(_distance, np.array_split(qd, 8 * workers))))
        t_dist_ours = time.perf_counter() - t

    import pinocchio as pin

    pr = build_pinocchio(robot)
    pool = pin.GeometryPool(pr.model, pr.geom_model, workers)
    qt = np.ascontiguousarray(q.T)
    coal_lab, t_coal = _timed(
        lambda: np.asarray(pin.computeCollisionsInParallel(workers, pool, qt, True), dtype=bool)
    )
    prc = build_pinocchio(robot, convex=True)
    dist_coal, t_dist_coal = _timed(pinocchio_min_distance, prc, qd)
    conv_poses = SelfCollisionLabeler(robot, "convex").poses(qd[:n_distance_naive])
    dist_naive, t_dist_naive = _timed(naive_min_distance, robot, conv_poses)

    thr = {
        "naive_fcl": n_naive / t_naive,
        "ours_1proc": n / t_ours1,
        "ours": n / t_ours,
        "coal": n / t_coal,
        "distance_naive_fcl": n_distance_naive / t_dist_naive,
        "distance_ours": n_distance / t_dist_ours,
        "distance_coal_1thread": n_distance / t_dist_coal,
    }
    res["configs_per_second"] = thr
    res["ratios"] = {
        "ours_vs_naive_fcl": thr["ours"] / thr["naive_fcl"],
        "ours_1proc_vs_naive_fcl": thr["ours_1proc"] / thr["naive_fcl"],
        "ours_vs_coal": thr["ours"] / thr["coal"],
        "distance_ours_vs_naive_fcl": thr["distance_ours"] / thr["distance_naive_fcl"],
        "distance_ours_vs_coal": thr["distance_ours"] / thr["distance_coal_1thread"],
    }
    res["agreement"] = {
        "labels_ours_vs_naive": float((ours[:n_naive] == naive).mean()),
        "labels_ours_vs_coal": float((ours == coal_lab).mean()),
        "labels_1proc_vs_workers": float((ours1 == ours).mean()),
        "distance_max_abs_diff_vs_coal_m": float(np.abs(dist_ours - dist_coal).max()),
        "distance_max_abs_diff_vs_naive_m": float(
            np.abs(dist_ours[:n_distance_naive] - dist_naive).max()
        ),
    }
    res["collided_fraction"] = float(ours.mean())
    return res

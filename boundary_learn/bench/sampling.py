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



def run_backends(
    robot: RobotModel,
    *,
    n: int = 200_000,
    shard_size: int = 10_000,
    workers: int = 2,
    repeats: int = 5,
    address: str | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Dataset-generation throughput, local process pool vs Ray, same shards, same workers.

    The job is ``sample self-collision``'s (uniform q, mesh labels; ``n`` rows in shards of
    ``shard_size``, one task each) without the disk writes, so only where the shards are
    computed differs. Runs alternate local / Ray ``repeats`` times; medians are reported (the
    machine may be shared). Each run builds its workers' contexts (robot model, FCL labeler) as a
    real command does — the local pool forks its processes, Ray reuses its running workers.

    * ``configs_per_second`` — steady state: rows of the results after the first ``workers``
      (the first wave, which carries the context build) over the time from the first wave's
      last result to the last one; includes every per-task cost (submission, transfer, the
      bounded in-flight window) but no start-up.
    * ``end_to_end_configs_per_second`` — ``n`` over the whole run (context build included).
    * ``ray_overhead_fraction`` — steady-state local / Ray − 1 (≤ 0.15 is the target);
      ``ray_overhead_end_to_end_fraction`` the same end to end.
    * ``ray_startup_seconds`` (``ray.init`` of a local Ray with ``workers`` CPUs, or connecting
      to ``address``) and ``ray_first_call_seconds`` (a warm-up call that starts Ray's worker
      processes and imports boundary_learn in them): paid once per command, reported apart;
      ``rows_from_which_ray_startup_within_target`` is the dataset size from which that fixed
      cost is itself ≤ 15 % of the local run's time.
    * ``identical`` — the shards of both backends compared byte for byte (sha256).
    """
    import hashlib
    import os

    from boundary_learn.sampling.backends import map_shards, ray_session
    from boundary_learn.sampling.self_collision import (
        SelfCollisionSamplerConfig,
        _init_context,
        generate_shard,
    )

    cfg = SelfCollisionSamplerConfig(n=n, shard_size=shard_size, seed=seed)
    cfg.validate()
    indices = list(range(cfg.n_shards))
    if len(indices) <= workers:
        raise ValueError(f"need more than {workers} shards (n / shard_size), got {len(indices)}")
    args = (robot.spec, cfg)

    def digest(results: dict[int, dict[str, np.ndarray]]) -> str:
        h = hashlib.sha256()
        for i in sorted(results):
            for k in sorted(results[i]):
                h.update(np.ascontiguousarray(results[i][k]).tobytes())
        return h.hexdigest()

    def timed_run(backend: str) -> tuple[float, float, str]:
        t0 = time.perf_counter()
        res: dict[int, dict[str, np.ndarray]] = {}
        stamps: list[tuple[float, int]] = []
        for i, cols in map_shards(generate_shard, indices, init=_init_context, init_args=args,
                                  workers=workers, backend=backend, address=address):
            res[i] = cols
            stamps.append((time.perf_counter(), len(cols["q"])))
        t_wave = stamps[workers - 1][0]
        steady_rows = sum(r for _, r in stamps[workers:])
        return stamps[-1][0] - t0, steady_rows / (stamps[-1][0] - t_wave), digest(res)

    load_before = os.getloadavg()
    total: dict[str, list[float]] = {"local": [], "ray": []}
    steady: dict[str, list[float]] = {"local": [], "ray": []}
    digests: set[str] = set()
    with ray_session(workers, address) as session:
        t = time.perf_counter()
        list(map_shards(generate_shard, indices[: 2 * session.slots], init=_init_context,
                        init_args=args, workers=workers, backend="ray", address=address))
        first_call = time.perf_counter() - t
        for _ in range(repeats):
            for backend in ("local", "ray"):
                tt, run_rate, dg = timed_run(backend)
                total[backend].append(tt)
                steady[backend].append(run_rate)
                digests.add(dg)
        slots = session.slots
    rate = {b: float(np.median(v)) for b, v in steady.items()}
    e2e = {b: n / float(np.median(v)) for b, v in total.items()}
    fixed = session.startup_seconds + first_call
    return {
        "job": f"sample self-collision (uniform, mesh labels), {n} rows in {len(indices)} "
               f"shards of {shard_size}, no disk writes",
        "workers": workers,
        "ray_cpus": slots,
        "ray_address": address,
        "repeats": repeats,
        "configs_per_second": rate,
        "end_to_end_configs_per_second": e2e,
        "steady_configs_per_second_runs": {b: [round(x) for x in v] for b, v in steady.items()},
        "seconds_per_run": {b: [round(x, 3) for x in v] for b, v in total.items()},
        "ray_overhead_fraction": rate["local"] / rate["ray"] - 1.0,
        "ray_overhead_end_to_end_fraction": e2e["local"] / e2e["ray"] - 1.0,
        "ray_overhead_target": 0.15,
        "meets_target": bool(rate["local"] / rate["ray"] - 1.0 <= 0.15),
        "ray_startup_seconds": session.startup_seconds,
        "ray_first_call_seconds": first_call,
        "rows_from_which_ray_startup_within_target": int(fixed / 0.15 * e2e["local"]),
        "identical": len(digests) == 1,
        "load_average_1_5_15min": {"before": [round(x, 2) for x in load_before],
                                   "after": [round(x, 2) for x in os.getloadavg()]},
        "cpu_count": os.cpu_count(),
    }

"""Throughput benchmark of :class:`MeshSDF` against trimesh and python-fcl, measured in one run.

``benchmark_mesh_sdf()`` returns a plain dict (JSON-serialisable) for the ``bench jsdf`` command.
trimesh and python-fcl are imported lazily, only here.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from boundary_learn.geometry.mesh_sdf import MeshSDF

__all__ = ["benchmark_mesh_sdf", "panda_link_mesh_path", "realistic_points"]


def panda_link_mesh_path(link: str = "link1") -> Path | None:
    """Path of a Panda collision STL from the installed ``example-robot-data`` wheel, or None."""
    try:
        from boundary_learn.robot.assets import example_robot_data_root

        path = (
            example_robot_data_root()
            / "robots"
            / "panda_description"
            / "meshes"
            / "collision"
            / f"{link}.stl"
        )
    except Exception:  # package missing or layout changed: the caller falls back
        return None
    return path if path.is_file() else None


def _sample_surface(
    v: NDArray[np.float64], f: NDArray[np.int64], n: int, rng: np.random.Generator
) -> NDArray[np.float64]:
    """``n`` points uniform on the surface (area-weighted face choice, uniform barycentrics)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    face = rng.choice(len(f), size=n, p=area / area.sum())
    r1 = np.sqrt(rng.random(n))[:, None]
    r2 = rng.random(n)[:, None]
    return (1 - r1) * a[face] + r1 * (1 - r2) * b[face] + r1 * r2 * c[face]


def realistic_points(sdf: MeshSDF, n: int, seed: int = 0) -> NDArray[np.float64]:
    """The benchmark's point mix (metres), shuffled.

    25% inside the mesh (rejection-sampled in the bounding box with ``sdf`` itself), 35% within
    3 cm of the surface (surface sample + random direction × U(0, 3 cm)), 25% uniform in the
    bounding box inflated by 10 cm, 15% uniform in a 2 m cube centred on the mesh.
    """
    rng = np.random.default_rng(seed)
    v, f = sdf.vertices, sdf.faces
    lo, hi = v.min(axis=0), v.max(axis=0)
    n_in, n_near, n_box = n * 25 // 100, n * 35 // 100, n * 25 // 100
    n_far = n - n_in - n_near - n_box
    inside: list[NDArray[np.float64]] = []
    got = 0
    while got < n_in:
        cand = rng.uniform(lo, hi, size=(max(1024, 2 * (n_in - got)), 3))
        cand = cand[sdf(cand) < 0.0]
        inside.append(cand)
        got += len(cand)
    direction = rng.normal(size=(n_near, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    near = _sample_surface(v, f, n_near, rng) + direction * rng.uniform(0.0, 0.03, (n_near, 1))
    box = rng.uniform(lo - 0.1, hi + 0.1, size=(n_box, 3))
    far = (lo + hi) / 2 + rng.uniform(-1.0, 1.0, size=(n_far, 3))
    pts = np.concatenate([np.concatenate(inside)[:n_in], near, box, far])
    rng.shuffle(pts)
    return pts


def _best_time(fn: Any, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def benchmark_mesh_sdf(
    n_points: int = 200_000,
    seed: int = 0,
    *,
    n_baseline: int = 5_000,
    mesh_path: str | Path | None = None,
    repeats: int = 3,
) -> dict[str, Any]:
    """Points/s of ``MeshSDF`` (one thread, and ``n_threads=None``) vs ``trimesh.proximity.
    signed_distance`` and a python-fcl loop (one ``fcl.distance`` mesh-vs-sphere call per point),
    all measured in this run on the same point mix (see :func:`realistic_points`); ratios are
    for the single-threaded ``ours``. Times are the best of ``repeats`` runs for ours, one run
    for the (much slower) baselines.

    The baselines run on the first ``n_baseline`` points (their rate is per point, so it scales).
    Uses the Panda ``link1`` collision mesh when example-robot-data is installed (or
    ``mesh_path``), else an icosphere (subdivisions=3, radius 0.1 m). Also reports the largest
    disagreement with each baseline on the subsample (trimesh: positive inside, so compared as
    ``-trimesh``; its ``closest_point`` may return the farther of two faces whose squared
    distances are within ``tol.merge`` = 1e-8 m², hence also the brute-force
    ``closest_point_naive``; fcl: unsigned, compared where ``|d|`` exceeds the probe radius) and
    the number of sign disagreements with trimesh where ``|d| > 1e-6`` m.
    """
    import fcl
    import trimesh

    from boundary_learn.geometry.fcl_shapes import fcl_bvh

    path = Path(mesh_path) if mesh_path is not None else panda_link_mesh_path("link1")
    mesh: Any
    if path is not None:
        mesh = trimesh.load(path, force="mesh")
        label = path.name
    else:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
        label = "icosphere(subdivisions=3, r=0.1)"
    t0 = time.perf_counter()
    sdf = MeshSDF.from_trimesh(mesh)  # n_threads=1, the default
    build_s = time.perf_counter() - t0
    sdf_mt = MeshSDF.from_trimesh(mesh, n_threads=None)
    pts = realistic_points(sdf, n_points, seed)
    sub = pts[:n_baseline]

    ours = sdf(pts)
    t_ours = _best_time(lambda: sdf(pts), repeats)
    t_ours_mt = _best_time(lambda: sdf_mt(pts), repeats)

    trimesh.proximity.signed_distance(mesh, sub[:10])  # warm-up: builds its r-tree / caches
    t0 = time.perf_counter()
    tm = np.asarray(trimesh.proximity.signed_distance(mesh, sub))
    t_tm = time.perf_counter() - t0

    radius = 1e-6
    mesh_obj = fcl.CollisionObject(fcl_bvh(mesh), fcl.Transform())
    probe = fcl.CollisionObject(fcl.Sphere(radius), fcl.Transform())
    request = fcl.DistanceRequest()
    fcl_d = np.empty(len(sub))
    t0 = time.perf_counter()
    for i, p in enumerate(sub):
        probe.setTranslation(p)
        fcl_d[i] = fcl.distance(mesh_obj, probe, request, fcl.DistanceResult())
    t_fcl = time.perf_counter() - t0

    rate = {
        "ours": n_points / t_ours,
        f"ours_{sdf_mt.n_threads}threads": n_points / t_ours_mt,
        "trimesh": len(sub) / t_tm,
        "python-fcl": len(sub) / t_fcl,
    }
    _, naive, _ = trimesh.proximity.closest_point_naive(mesh, sub)
    mine = ours[: len(sub)]
    far_enough = np.abs(mine) > 10 * radius
    clear = np.abs(mine) > 1e-6
    return {
        "mesh": label,
        "n_triangles": len(mesh.faces),
        "n_points": int(n_points),
        "n_baseline_points": len(sub),
        "build_seconds": build_s,
        "points_per_second": rate,
        "ratios": {
            "ours/trimesh": rate["ours"] / rate["trimesh"],
            "ours/python-fcl": rate["ours"] / rate["python-fcl"],
        },
        "max_abs_diff_m": {
            "trimesh": float(np.max(np.abs(mine + tm))),
            "trimesh_bruteforce_unsigned": float(np.max(np.abs(np.abs(mine) - naive))),
            "python-fcl": float(
                np.max(np.abs(np.abs(mine[far_enough]) - (fcl_d[far_enough] + radius)))
            ),
        },
        "sign_disagreements_vs_trimesh": int(
            np.count_nonzero((mine < 0)[clear] != (tm > 0)[clear])
        ),
    }

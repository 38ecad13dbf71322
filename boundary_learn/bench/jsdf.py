"""``bench jsdf``: exact signed point-link distances per second, ours vs trimesh vs python-fcl.

For every Panda collision mesh, on the same realistic point mix (inside, near surface, inflated
box, far), in one run: ours (:class:`~boundary_learn.geometry.MeshSDF`, one thread),
``trimesh.proximity.signed_distance`` and one python-fcl ``distance`` call per point (unsigned,
BVH mesh vs a tiny sphere). Throughputs are aggregated over links as total points / total time.
Also times end-to-end JSDF dataset generation (sampling + FK + distances to all 9 bodies).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from boundary_learn.geometry._bench import benchmark_mesh_sdf
from boundary_learn.robot.model import RobotModel


def run(robot: RobotModel, *, n_points: int = 50_000, n_baseline: int = 2_000,
        dataset_configs: int = 40, workers: int = 2) -> dict[str, Any]:
    per_link: dict[str, Any] = {}
    t_sum = {"ours": 0.0, "trimesh": 0.0, "python-fcl": 0.0}
    n_sum = {"ours": 0, "trimesh": 0, "python-fcl": 0}
    for name, g in robot.geometry.items():
        src = Path(g.sources[0])
        if not src.is_file() or len(g.pieces) != 1:
            continue  # primitive-only links (finger boxes): covered by the dataset timing
        r = benchmark_mesh_sdf(n_points, mesh_path=src, n_baseline=n_baseline, repeats=1)
        per_link[name] = {"triangles": r["n_triangles"], **r["points_per_second"],
                          "max_abs_diff_m": r["max_abs_diff_m"]}
        for k in t_sum:
            n = n_points if k == "ours" else r["n_baseline_points"]
            t_sum[k] += n / r["points_per_second"][k]
            n_sum[k] += n
    rate = {k: n_sum[k] / t_sum[k] for k in t_sum}
    from boundary_learn.sampling.jsdf import JsdfSamplerConfig, sample_jsdf

    with tempfile.TemporaryDirectory() as tmp:
        cfg = JsdfSamplerConfig(configs=dataset_configs, points_per_config=1000,
                                configs_per_shard=max(1, dataset_configs // (2 * workers)))
        t0 = time.perf_counter()
        s = sample_jsdf(robot, cfg, Path(tmp) / "d", workers=workers)
        wall = time.perf_counter() - t0
    full = 5000 * 1000 * s["links"]
    return {
        "robot": robot.name,
        "point_link_distances_per_second": rate,
        "per_link": per_link,
        "ratios": {"ours_vs_trimesh": rate["ours"] / rate["trimesh"],
                   "ours_vs_fcl": rate["ours"] / rate["python-fcl"]},
        "dataset": {
            "configs": dataset_configs, "points_per_config": 1000, "links": s["links"],
            "workers": workers, "wall_seconds": wall,
            "point_link_distances_per_second": s["rows"] * s["links"] / wall,
            "projected_5000x1000_seconds": full / (s["rows"] * s["links"] / wall),
        },
    }

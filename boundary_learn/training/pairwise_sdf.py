"""Build the composed-SDF pairwise SCA form from a structured JSDF and the link meshes.

No new network is trained: the per-link SDF networks of a structured JSDF model (its own
certified near-surface accuracy) are composed, pair by pair, with K surface points of the other
link (farthest-point samples of its collision mesh), as described in
:mod:`boundary_learn.export.pairwise_sdf`. The pair margins start at 0; certify them with
:func:`boundary_learn.certify.pairwise.certify_pairs` on exact per-pair data.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn._version import __version__
from boundary_learn.errors import ConfigError
from boundary_learn.export.modelfile import write_model_file
from boundary_learn.export.pairwise_sdf import pairwise_sdf_arrays, surface_points

__all__ = ["compose_pairwise_sdf"]


def _depth(tree: Any, link: str) -> int:
    i, d = tree.link_index(link), 0
    while i > 0:
        i = int(tree.parent[i])
        d += 1
    return d


def compose_pairwise_sdf(robot: Any, jsdf: Any, out: str | Path, *,
                         pairs: list[tuple[str, str]] | None = None, k_points: int = 48,
                         tau_m: float = 0.001, seed: int = 0) -> Path:
    """Write the composed-SDF model for ``robot``'s ``pairs`` (default: every checked pair)."""
    t0 = time.perf_counter()
    if getattr(jsdf, "form", None) != "structured":
        raise ConfigError("the composed-SDF form needs a structured JSDF model (per-link SDFs)")
    if jsdf.urdf_sha256 != robot.urdf_sha256:
        raise ConfigError("the JSDF model was trained for another robot (URDF hash differs)")
    if k_points < 1 or not tau_m > 0:
        raise ConfigError(f"k_points must be ≥ 1 and tau_m > 0, got {k_points}, {tau_m}")
    pairs = list(robot.allowed_pairs if pairs is None else pairs)
    sdf_links = list(jsdf.link_names)
    tree = robot.tree
    ordered, used, pts, cover = [], [], [], []
    for a, b in pairs:
        cands = [x for x in (a, b) if x in sdf_links]
        if not cands:
            raise ConfigError(f"pair {a}–{b}: the JSDF has an SDF for neither link")
        s = min(cands, key=lambda x: _depth(tree, x))
        o = b if s == a else a
        ordered.append((s, o))
        used.append(sdf_links.index(s))
        p, r = surface_points(robot.geometry[o].mesh, k_points, seed=seed)
        pts.append(p)
        cover.append(r)
    keep = sorted(set(used))
    nets = [jsdf.nets[j] for j in keep]
    base = np.asarray(jsdf.base)[keep]
    pair_sdf = [keep.index(j) for j in used]
    meta: dict[str, Any] = {
        "kind": "sca",
        "form": "pairwise_sdf",
        "robot": robot.identity(),
        "architecture": {"sdf_widths": nets[0].widths, "activation": "tanh",
                         "points_per_pair": k_points,
                         "input": "surface points of one link in the other's frame"},
        "units": {"input": "rad", "output": "m (smooth min over pairs and points of SDF − "
                  "pair margin)"},
        "sign": "positive = free",
        "pairwise": {
            "pairs": [list(p) for p in ordered],
            "robot_pairs": [list(p) for p in pairs],
            "sdf_links": [sdf_links[j] for j in keep],
            "pair_sdf": pair_sdf,
            "covering_radius_m": cover,
            "smooth_min_tau_m": float(tau_m),
            "aggregate": "smooth minimum (log-sum-exp) over pairs and points",
        },
        "kinematics": {"link_names": list(tree.link_names),
                       "joint_names": list(tree.joint_names)},
        "training": {"source_jsdf": str(getattr(jsdf, "path", "")),
                     "source_jsdf_sha256": jsdf.meta.get("meta_sha256"),
                     "source_jsdf_certified_margin_m":
                         (jsdf.meta.get("certification") or {}).get("margin"),
                     "point_seed": seed, "seconds": time.perf_counter() - t0},
        "metrics": {},
        "toolkit_version": __version__,
    }
    arrays = pairwise_sdf_arrays(tree, nets, base, np.stack(pts), np.zeros(len(ordered)))
    return write_model_file(out, arrays, meta)

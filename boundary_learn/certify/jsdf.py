"""Certify a learned joint-space signed distance field (JSDF) near each link, against exact
geometry: the C3 margin the controller needs.

C3 keeps h = Γ_JSDF,i(q, c) − r − ε ≥ 0 for every link i and sphere (centre c, radius r). The
true clearance d_i(q, c) − r is then ≥ 0 wherever the model does not **over-estimate** the
distance by more than ε: Γ_i − d_i ≤ ε at every (q, c) with d_i(q, c) ≤ r. Under-estimation
only makes the controller more careful. :func:`certify_jsdf` measures the over-estimation
e = Γ_i(q, x) − d_i(q, x) (m) where it matters:

* **samples**: for every link body i, ``n`` pairs (q, x): q uniform in the joint range the
  model was trained on (the limits widened by 5 % of the range, as its data; or the limits
  themselves), x = T_i(q)·p with p = a point drawn uniformly (by area) on the body's collision
  surface, moved by t·n along its outward normal, t uniform in [``band_min_m``, ``band_max_m``];
  kept when its exact distance d_i (the mesh SDF of :mod:`boundary_learn.geometry.mesh_sdf`,
  the same bodies and convex-hull substitutions as the JSDF data and the simulation's ground
  truth) lies in that band. Every draw uses its own seeded stream.
* **statistics**: per link and overall, the quantiles p50/p90/p99/p99.9 and the max of e and of
  |e|, the share of points the model over-estimates, the same per true-distance bin.
* **certified margin** ε\\* = max(0, max e) over all links (m), and per link. Wilks' tolerance
  bound: for n i.i.d. samples the probability mass above their maximum exceeds p with
  probability (1 − p)ⁿ, which is the one-sided Clopper–Pearson bound for 0 of n — with 95 %
  confidence, the fraction of (q, x) of link i's band (as sampled) whose over-estimation exceeds
  ε\\* is ≤ 1 − 0.05^(1/n) ≈ 3/n (``exceed_ub95``).

What it covers: spheres whose radius lies in the band (the controller's sphere centre is at
true distance r from the link when the clearance reaches 0). :func:`covers_radius` says whether a
certification covers a radius; the simulation records it.

Nothing here imports torch.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn._version import __version__
from boundary_learn.certify.stats import clopper_pearson_upper
from boundary_learn.errors import ConfigError

__all__ = ["JsdfCertification", "band_points", "certify_jsdf", "check_band", "covers_radius"]

Progress = Callable[[str, int, int], None]

#: Quantiles reported for the over-estimation e = Γ − d (and |e|).
QUANTILES = (50, 90, 99, 99.9)
#: Edges (m) of the true-distance bins reported inside the band.
DISTANCE_BINS_M = (0.0, 0.01, 0.02, 0.05, 0.10, 0.15, 0.20, 0.30, 0.50, 1.0)

# Stream tags of SeedSequence([seed, tag, link]): configurations and points per link.
_TAG_Q, _TAG_X = 21, 22


@dataclass
class JsdfCertification:
    """Result of :func:`certify_jsdf` (``to_dict()`` is JSON-able; see the module docstring).

    Attributes:
        margin: certified C3 margin ε\\* (m, ≥ 0): max over-estimation over every sample.
        max_over_estimation_m: the max of e over every sample (m; may be negative).
        n: samples over all links; exceed_ub95: the largest per-link 95 % bound on the share
            of (q, x) in a link's band whose over-estimation exceeds ε\\*.
        overall, per_link: statistics (see :func:`_stats`); per_link also has its own margin.
        by_distance: statistics per true-distance bin (all links pooled).
        config, model: what was certified and how.
    """

    margin: float
    max_over_estimation_m: float
    n: int
    exceed_ub95: float
    overall: dict[str, Any]
    per_link: dict[str, dict[str, Any]]
    by_distance: list[dict[str, Any]]
    config: dict[str, Any]
    model: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    toolkit_version: str = __version__

    def to_dict(self) -> dict[str, Any]:
        d = {"kind": "jsdf", **asdict(self)}
        return json.loads(json.dumps(d, default=_plain))


def _plain(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def covers_radius(cert: dict[str, Any] | None, radius_m: float) -> bool:
    """Does the JSDF certification ``cert`` (a model file's ``certification``) cover spheres of
    radius ``radius_m`` (m)? True when the radius lies in its distance band."""
    if not cert or cert.get("kind") != "jsdf":
        return False
    c = cert.get("config", {})
    lo, hi = float(c.get("band_min_m", 0.0)), float(c.get("band_max_m", 0.0))
    return lo - 1e-12 <= float(radius_m) <= hi + 1e-12


def check_band(band_min_m: float, band_max_m: float) -> None:
    """ConfigError unless 0 ≤ band_min_m < band_max_m ≤ 1 (m, finite)."""
    if not (math.isfinite(band_min_m) and math.isfinite(band_max_m)
            and 0.0 <= band_min_m < band_max_m):
        raise ConfigError(
            f"the distance band (--band, m) must be finite with 0 <= min < max, got "
            f"[{band_min_m}, {band_max_m}]; give e.g. --band 0.15")
    if band_max_m > 1.0:
        raise ConfigError(f"--band {band_max_m} m reaches beyond 1 m from the links, where no "
                          "obstacle constraint needs a margin; give at most 1")


def band_points(body: Any, n: int, band_min_m: float, band_max_m: float,
                rng: np.random.Generator, *, max_rounds: int = 50
                ) -> tuple[np.ndarray, np.ndarray]:
    """n body-frame points at exact distance in [band_min_m, band_max_m] (m) from ``body``
    (a :class:`~boundary_learn.sampling.jsdf.BodyGeometry`): surface point (uniform by area)
    + t·normal, t uniform in the band, kept when the exact distance is in the band.
    Returns (points (n, 3), distance (n,)); fewer points only if the band is (nearly) never hit.
    """
    import trimesh

    pts: list[np.ndarray] = []
    dist: list[np.ndarray] = []
    got = 0
    for _ in range(max_rounds):
        if got >= n:
            break
        m = max(1024, int(1.3 * (n - got)))
        surf, fidx = trimesh.sample.sample_surface(body.mesh, m, seed=rng)
        normals = np.asarray(body.mesh.face_normals[fidx])
        t = band_min_m + (band_max_m - band_min_m) * rng.random(m)
        cand = np.asarray(surf) + t[:, None] * normals
        d = np.asarray(body.sdf(cand), dtype=np.float64)
        keep = np.flatnonzero((d >= band_min_m) & (d <= band_max_m))[: n - got]
        pts.append(cand[keep])
        dist.append(d[keep])
        got += len(keep)
    if not pts:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(pts), np.concatenate(dist)


def _q(values: np.ndarray, qs: Sequence[float] = QUANTILES) -> dict[str, float | None]:
    if values.size == 0:
        return {f"p{q:g}": None for q in qs}
    return {f"p{q:g}": float(v) for q, v in zip(qs, np.percentile(values, qs), strict=True)}


def _stats(e: np.ndarray) -> dict[str, Any]:
    """Statistics of over-estimations e (m): n, max, quantiles of e and |e|, share e > 0."""
    n = int(e.size)
    return {
        "n": n,
        "max_over_estimation_m": float(e.max()) if n else None,
        "over_estimation_quantiles_m": _q(e),
        "abs_error_quantiles_m": _q(np.abs(e)),
        "mean_abs_error_m": float(np.abs(e).mean()) if n else None,
        "over_estimated_fraction": float((e > 0).mean()) if n else None,
    }


def certify_jsdf(
    model: Any,
    robot: Any,
    *,
    n: int = 20_000,
    band_min_m: float = 0.0,
    band_max_m: float = 0.15,
    seed: int = 0,
    joint_range: str = "trained",
    chunk: int = 20_000,
    n_threads: int = 1,
    progress: Progress | None = None,
) -> JsdfCertification:
    """Measure ``model``'s over-estimation of distance near every link and derive the
    certified C3 margin (see the module docstring).

    Args:
        model: a JSDF evaluator (:class:`~boundary_learn.export.jsdf.JSDFModel`).
        robot: the :class:`~boundary_learn.robot.model.RobotModel` it was trained for (exact
            geometry; checked by the caller).
        n: (q, x) samples per link body.
        band_min_m, band_max_m: the band of true distances (m) from each link surface.
        seed: master seed; link i's configurations and points use their own streams.
        joint_range: ``"trained"`` (the limits widened by 5 % of the range, the model's data)
            or ``"limits"`` (the joint limits).
        chunk: rows per model evaluation.
        n_threads: threads of the exact mesh SDF.
        progress: optional ``progress(stage, done, total)`` callback.
    """
    from boundary_learn.sampling.jsdf import body_geometry

    t0 = time.perf_counter()
    if n <= 0:
        raise ConfigError(f"--n must be a positive number of samples per link, got {n}")
    check_band(band_min_m, band_max_m)
    if joint_range not in ("trained", "limits"):
        raise ConfigError(f"joint_range must be 'trained' or 'limits', got {joint_range!r}")
    if chunk <= 0:
        raise ConfigError("chunk must be > 0")
    if getattr(model, "kind", "") != "jsdf":
        raise ConfigError("certify_jsdf needs a JSDF model")
    lower = np.asarray(model.lower, dtype=np.float64)
    upper = np.asarray(model.upper, dtype=np.float64)
    if joint_range == "trained":
        lo = np.asarray(model.q_low, dtype=np.float64) + 1e-9
        hi = np.asarray(model.q_high, dtype=np.float64) - 1e-9
    else:
        lo, hi = lower, upper
    bodies = {b.name: b for b in body_geometry(robot, n_threads=n_threads)}
    missing = [name for name in model.link_names if name not in bodies]
    if missing:
        raise ConfigError(f"the model's links {missing} are not JSDF bodies of robot "
                          f"{robot.name} ({', '.join(bodies)})")
    tree = robot.tree
    all_e: list[np.ndarray] = []
    all_d: list[np.ndarray] = []
    per_link: dict[str, dict[str, Any]] = {}
    ub_links: list[float] = []
    for li, name in enumerate(model.link_names):
        e, d, st, ub = _link_errors(model, tree, bodies[name], li, name, lo, hi, n, band_min_m,
                                    band_max_m, seed, chunk, progress)
        per_link[name] = st
        ub_links.append(ub)
        all_e.append(e)
        all_d.append(d)
    e_all, d_all = np.concatenate(all_e), np.concatenate(all_d)
    edges = [x for x in DISTANCE_BINS_M if band_min_m < x < band_max_m]
    edges = [band_min_m, *edges, band_max_m]
    bins = []
    for a, b in itertools.pairwise(edges):
        sel = (d_all >= a) & ((d_all < b) | ((b == band_max_m) & (d_all <= b)))
        bins.append({"from_m": a, "to_m": b, **_stats(e_all[sel])})
    max_e = float(e_all.max())
    info = _model_info(model)
    config = {
        "n_per_link": n, "links": list(model.link_names), "band_min_m": band_min_m,
        "band_max_m": band_max_m, "seed": seed, "joint_range": joint_range,
        "q_low": lo.tolist(), "q_high": hi.tolist(),
        "sampling": "q uniform in the joint range; x = surface point (uniform by area) + t·"
                    "outward normal, t uniform in the band, kept where the exact distance is "
                    "in the band; per link, independent streams",
        "truth": "exact mesh signed distance (m) to each JSDF body (the simulation's ground "
                 "truth: same bodies, same convex-hull substitutions)",
        "margin": "max over every sample of the over-estimation Γ − d (m), at least 0",
        "confidence_bound": "one-sided 95 % Clopper–Pearson for 0 exceedances of n per link "
                            "(Wilks' tolerance bound on the sample maximum)",
    }
    return JsdfCertification(
        margin=max(0.0, max_e), max_over_estimation_m=max_e, n=int(e_all.size),
        exceed_ub95=max(ub_links), overall=_stats(e_all), per_link=per_link, by_distance=bins,
        config=config, model=info, seconds=time.perf_counter() - t0)


def _link_errors(model: Any, tree: Any, body: Any, li: int, name: str, lo: np.ndarray,
                 hi: np.ndarray, n: int, band_min_m: float, band_max_m: float, seed: int,
                 chunk: int, progress: Progress | None
                 ) -> tuple[np.ndarray, np.ndarray, dict[str, Any], float]:
    """(over-estimations Γ − d, true distances d, statistics, 95 % exceedance bound) of link
    ``li`` at ``n`` band points of its body, in uniform configurations of [lo, hi]."""
    what = f"link {name}"
    if progress is not None:
        progress(what, 0, n)
    rq = np.random.default_rng(np.random.SeedSequence([seed, _TAG_Q, li]))
    rx = np.random.default_rng(np.random.SeedSequence([seed, _TAG_X, li]))
    p, d = band_points(body, n, band_min_m, band_max_m, rx)
    if len(p) < n:
        raise ConfigError(
            f"link {name}: only {len(p)} of {n} points fall at true distance "
            f"{band_min_m}–{band_max_m} m from its collision mesh; widen the band")
    q = lo + rq.random((n, lo.size)) * (hi - lo)
    ti = tree.forward(q, [tree.link_index(name)])[:, 0]  # (n, 4, 4)
    x = np.einsum("bij,bj->bi", ti[:, :3, :3], p) + ti[:, :3, 3]
    g = np.empty(n)
    for s in range(0, n, chunk):
        g[s : s + chunk] = model.value(q[s : s + chunk], x[s : s + chunk])[:, li]
        if progress is not None:
            progress(what, min(s + chunk, n), n)
    e = g - d
    st = _stats(e)
    ub = clopper_pearson_upper(0, n)
    st.update(margin_m=max(0.0, float(e.max())), exceed_ub95=ub,
              true_distance_m=[float(d.min()), float(d.max())])
    return e, d, st, ub


def _model_info(model: Any) -> dict[str, Any]:
    """What the certificate records of the model it measured (kind, form, robot, hashes)."""
    meta = getattr(model, "meta", {}) or {}
    info: dict[str, Any] = {}
    if meta:
        from boundary_learn.certify.certify import model_digest

        info = {"kind": "jsdf", "form": meta.get("form"), "robot": meta["robot"].get("name"),
                "urdf_sha256": meta["robot"].get("urdf_sha256"),
                "arrays_sha256": model_digest(meta)}
        if getattr(model, "path", None) is not None:
            info["file"] = Path(model.path).name
    return info

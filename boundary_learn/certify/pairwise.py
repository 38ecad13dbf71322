"""Per-pair certified margins of the pairwise SCA form, against exact per-pair geometry.

For each head ĥ_p of a :class:`~boundary_learn.export.pairwise.PairwiseSCAModel` this finds the
smallest margin ε_p (m) such that, on fresh samples, the pair's superlevel set {ĥ_p ≥ ε_p}
holds no configuration where the pair collides:

1. **superlevel set** — ε_p starts at the largest ĥ_p over the colliding rows of fresh
   per-pair data (uniform + pair-focused near-contact rows, another seed than training), plus
   ``delta_m``: above it, none of those rows collides;
2. **level set** — ``n_level`` points of {ĥ_p = ε_p} are projected from fresh uniform seeds by
   Newton steps on the pair's chain joints; seeds that leave the joint box are clipped onto its
   faces and kept when they converge there (points at the joint limits are part of the set). The
   pair is labelled exactly at every point; while any collides, ε_p grows by ``step_m`` and a
   fresh level set is drawn. The last level set (0 colliding of N) gives the one-sided 95 %
   Clopper–Pearson bound on the colliding fraction *of that pair's level set as sampled* and the
   true-distance percentiles on it.

The aggregate Γ = smin_τ(ĥ_p − ε_p) ≤ min_p(ĥ_p − ε_p), so Γ ≥ 0 implies every pair is in its
certified superlevel set: the per-pair certificates are what the aggregate stands on (the
aggregate level set can still be checked with :func:`boundary_learn.certify.certify`).
Pair margins are written into the model file (``pair_margin_m``) with the record under
``certification_pairs``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from boundary_learn.certify.stats import clopper_pearson_upper, distance_percentiles
from boundary_learn.export.pair_kinematics import PairKinematics
from boundary_learn.export.tanh_core import mlp_value, mlp_value_grad

__all__ = ["PairEvaluator", "certify_pairs", "project_pair_level"]


class PairEvaluator:
    """One head ĥ_p of a pairwise model: value and q-gradient (B, n) → (B,), (B, n)."""

    def __init__(self, model: Any, p: int) -> None:
        self.head = model.heads[p]
        tree = model.tree
        a, b = model.pair_links[p]
        self.kin = PairKinematics(tree, [(tree.link_index(a), tree.link_index(b))],
                                  model.n_joints)
        self.chain = self.kin.chain_q[0]

    def value(self, q: np.ndarray) -> np.ndarray:
        return mlp_value(self.head, self.kin.features(q)[:, 0])[:, 0]

    def value_and_gradient(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f, jq = self.kin.jacobian(q)
        v, gf = mlp_value_grad(self.head, f[:, 0])
        return v, np.einsum("bf,bfn->bn", gf, jq[:, 0])


def project_pair_level(ev: Any, level: float, q0: np.ndarray, lower: np.ndarray,
                       upper: np.ndarray, *, iters: int = 20, tol: float = 1e-6
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Newton-project q0 (B, n) onto {ĥ_p = level} within the box; (points, converged mask).

    Steps q ← clip(q − (ĥ − level) ∇ĥ / |∇ĥ|², box), at most 0.5 rad each, on the seeds not yet
    converged; clipping puts a seed that would leave the box on the box face, and a seed that
    converges there is kept (points at the joint limits belong to the level set)."""
    q = q0.copy()
    active = np.arange(len(q))
    for _ in range(iters):
        if active.size == 0:
            break
        v, g = ev.value_and_gradient(q[active])
        r = v - level
        done = np.abs(r) < tol
        active = active[~done]
        r, g = r[~done], g[~done]
        if active.size == 0:
            break
        gg = np.einsum("bn,bn->b", g, g)
        step = -(r / np.maximum(gg, 1e-12))[:, None] * g
        nrm = np.linalg.norm(step, axis=1, keepdims=True)
        step *= np.minimum(1.0, 0.5 / np.maximum(nrm, 1e-12))
        q[active] = np.clip(q[active] + step, lower, upper)
    ok = np.ones(len(q), dtype=bool)
    ok[active] = False
    if active.size:
        ok[active] = np.abs(ev.value(q[active]) - level) < tol
    return q, ok


def certify_pairs(model: Any, robot: Any, data: Any, *, n_level: int = 4000,
                  delta_m: float = 1e-4, step_m: float = 0.002, max_rounds: int = 40,
                  seed: int = 0, progress: Any = None,
                  pair_distance: Any = None) -> dict[str, Any]:
    """Certified margins ε_p (see module docstring). ``data``: fresh
    :class:`~boundary_learn.sampling.pair_data.PairData` (not the training seed) with the
    model's pairs; ``pair_distance(q (B, n), p) -> (B,)``: the exact pair distance (m; default:
    python-fcl on the robot's collision geometry). Returns ``{"pair_margin_m": [...],
    "pairs": [record per pair], ...}``."""
    t0 = time.perf_counter()
    if pair_distance is None:
        from boundary_learn.sampling.labeler import SelfCollisionLabeler
        from boundary_learn.sampling.pair_data import label_pairs

        lab = SelfCollisionLabeler(robot, "convex", pairs=model.pair_links)

        def pair_distance(q: np.ndarray, p: int) -> np.ndarray:
            return label_pairs(lab, q, p)
    lo, hi = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 41]))
    margins, records = [], []
    for p, pair in enumerate(model.pair_links):
        pe = getattr(model, "pair_evaluator", None)
        ev = pe(p) if callable(pe) else PairEvaluator(model, p)
        key = pair if pair in data.pairs else (pair[1], pair[0])
        if key not in data.pairs:
            raise ValueError(f"pair {pair} is not in the certification data")
        q, d = data.rows(data.pairs.index(key))
        h = ev.value(q)
        col = d <= 0.0
        eps0 = float(h[col].max()) + delta_m if col.any() else delta_m
        eps = eps0
        rounds = 0
        while True:
            rounds += 1
            seeds = lo + rng.random((2 * n_level, lo.size)) * (hi - lo)
            pts, ok = project_pair_level(ev, eps, seeds, lo, hi)
            pts = pts[ok][:n_level]
            dist = np.asarray(pair_distance(pts, p), dtype=np.float64)
            bad = int((dist <= 0.0).sum())
            if bad == 0 or rounds >= max_rounds:
                break
            eps += step_m
        above = h > eps
        records.append({
            "pair": list(pair),
            "chain_joints": [robot.joint_names[j] for j in ev.chain],
            "margin_m": eps,
            "superlevel_margin_m": eps0,
            "rows_checked": len(q), "rows_colliding": int(col.sum()),
            "false_accepts_rows": int((col & above).sum()),
            "free_rows_rejected_fraction": float(((~col) & ~above).sum() / max(1, (~col).sum())),
            "level_points": len(pts), "level_colliding": bad,
            "level_colliding_ub95": clopper_pearson_upper(bad, len(pts)) if len(pts) else None,
            "level_distance_m": distance_percentiles(dist) if len(pts) else None,
            "level_rounds": rounds, "certified": bad == 0,
        })
        margins.append(eps)
        if progress is not None:
            progress(p, len(model.pair_links), records[-1])
    return {
        "kind": "pairwise",
        "pair_margin_m": margins,
        "pairs": records,
        "certified": all(r["certified"] for r in records),
        "n_level": n_level, "seed": seed, "delta_m": delta_m, "step_m": step_m,
        "data": {k: data.manifest.get(k) for k in ("n_uniform", "n_focused_per_pair", "seed")},
        "covers": ("per pair: the superlevel set {head >= margin} on the fresh data rows and "
                   "the level set {head = margin} as sampled by projection from uniform seeds "
                   "(joint-limit faces included); the Clopper-Pearson bound is over that "
                   "sampled level set"),
        "seconds": time.perf_counter() - t0,
    }


def write_pair_margins(src: Any, dst: Any, record: dict[str, Any]) -> Any:
    """Copy the pairwise model file ``src`` to ``dst`` with the certified pair margins of
    ``record`` (:func:`certify_pairs`) and the record under ``certification_pairs``; an aggregate
    certification the file carried is dropped (it was for other margins)."""
    from boundary_learn.export.modelfile import read_model_file, write_model_file

    meta, arrays = read_model_file(src)
    if meta.get("form") != "pairwise":
        raise ValueError(f"{src} is not a pairwise SCA model")
    margins = np.asarray(record["pair_margin_m"], dtype=np.float64)
    if margins.shape != arrays["pair_margin_m"].shape:
        raise ValueError("the record's pair margins do not match the model's pairs")
    arrays = dict(arrays)
    arrays["pair_margin_m"] = margins
    meta = {k: v for k, v in meta.items()
            if k not in ("array_sha256", "meta_sha256", "certification")}
    meta["certification_pairs"] = record
    return write_model_file(dst, arrays, meta)

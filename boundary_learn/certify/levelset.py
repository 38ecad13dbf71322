"""Sampling a learned level set {q : Γ(q) = L} inside the joint limits (numpy only).

Uniform seeds are projected onto the set with Newton steps along the gradient,

    q ← clip(q − (Γ(q) − L) ∇Γ / ‖∇Γ‖²),

(the step capped at ``max_step_rad``, every iterate clipped into the joint box) until
|Γ − L| ≤ ``tol``. Projection alone covers the set in proportion to the basins of the seeds, so
part of the sample is then spread along the set: tangent random walks (steps orthogonal to ∇Γ,
scaled per joint by its range) re-projected after every step, started preferentially from points
in sparse regions. Every returned point satisfies |Γ − L| ≤ tol and lies inside [lower, upper].

The evaluator is generic: anything with ``evaluate(Q) -> (value (B,), grad (B, n), ...)``, or a
``value_and_gradient(Q)`` method; exported MLP models (``.net``) use a first-order pass only
(:func:`~boundary_learn.export.tanh_core.mlp_value_grad`, float32 or float64 as the weights).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from boundary_learn.export.tanh_core import MLPWeights, mlp_value, mlp_value_grad


def value_and_gradient(evaluator: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Γ (B,), ∇Γ (B, n)) of a generic evaluator at configurations ``q`` (B, n)."""
    net = getattr(evaluator, "net", None)
    if isinstance(net, MLPWeights) and net.n_out == 1:
        imap = getattr(evaluator, "input_map", None)
        if imap is None:
            return mlp_value_grad(net, q)
        v, gu = mlp_value_grad(net, imap.features(q))  # periodic inputs: chain rule to q
        return v, imap.gradient(q, gu)
    vg = getattr(evaluator, "value_and_gradient", None)
    if callable(vg):
        v, g = vg(q)
    else:
        out = evaluator.evaluate(q)
        v, g = out[0], out[1]
    return np.asarray(v, dtype=np.float64).reshape(len(q)), np.asarray(g, dtype=np.float64)


def value_only(evaluator: Any, q: np.ndarray) -> np.ndarray:
    """Γ (B,) of a generic evaluator (a forward pass only for exported MLPs)."""
    net = getattr(evaluator, "net", None)
    if isinstance(net, MLPWeights) and net.n_out == 1:
        imap = getattr(evaluator, "input_map", None)
        u = q if imap is None else imap.features(q)
        return mlp_value(net, u.astype(net.weights[0].dtype, copy=False))[:, 0]
    return value_and_gradient(evaluator, q)[0]


@dataclass
class LevelSetSample:
    """Points on {Γ = level} inside the joint limits.

    Attributes:
        q: (N, n) configurations, rad.
        value: (N,) Γ at ``q`` (model units).
        residual: (N,) Γ − level; |residual| ≤ ``tol``.
        seed_index: (N,) index of the uniform seed each point descends from (a spread point
            carries the index of the projected seed its walk started at).
        spread: (N,) bool, True for points produced by a tangent walk.
        level, tol: the level and the convergence tolerance (model units).
        n_seeds: seeds projected; n_converged: seeds whose projection converged.
        coverage: diagnostics from :func:`coverage` (normalised joint coordinates).
    """

    q: np.ndarray
    value: np.ndarray
    residual: np.ndarray
    seed_index: np.ndarray
    spread: np.ndarray
    level: float
    tol: float
    n_seeds: int
    n_converged: int
    coverage: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.q.shape[0])

    @property
    def converged_fraction(self) -> float:
        return self.n_converged / self.n_seeds if self.n_seeds else 0.0


class _Float32MLP:
    """A float32 copy of an exported MLP: ~4× faster GEMMs for the coarse Newton phase."""

    def __init__(self, net: MLPWeights) -> None:
        self.net = MLPWeights(tuple(w.astype(np.float32) for w in net.weights),
                              tuple(b.astype(np.float32) for b in net.biases))


_F32_CACHE: dict[int, tuple[MLPWeights, _Float32MLP]] = {}


def _float32_twin(evaluator: Any) -> _Float32MLP | None:
    net = getattr(evaluator, "net", None)
    if not (isinstance(net, MLPWeights) and net.n_out == 1):
        return None
    if getattr(evaluator, "input_map", None) is not None:
        return None  # periodic inputs: the float64 path (which applies the map)
    hit = _F32_CACHE.get(id(net))
    if hit is None or hit[0] is not net:
        if len(_F32_CACHE) > 8:
            _F32_CACHE.clear()
        hit = (net, _Float32MLP(net))
        _F32_CACHE[id(net)] = hit
    return hit[1]


def _newton(
    evaluator: Any, q: np.ndarray, level: float, lower: np.ndarray, upper: np.ndarray,
    tol: float, max_iter: int, max_step_rad: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = np.clip(q, lower, upper)
    b = q.shape[0]
    val = np.full(b, np.nan)
    conv = np.zeros(b, dtype=bool)
    active = np.arange(b)
    for it in range(max_iter + 1):
        if active.size == 0:
            break
        v, g = value_and_gradient(evaluator, q[active])
        val[active] = v
        r = v - level
        ok = np.abs(r) <= tol
        conv[active[ok]] = True
        g2 = np.einsum("ij,ij->i", g, g)
        keep = ~ok & np.isfinite(r) & (g2 > 1e-24)
        if it == max_iter:
            break
        active, r, g, g2 = active[keep], r[keep], g[keep], g2[keep]
        step = (r / g2)[:, None] * g
        norm = np.linalg.norm(step, axis=1)
        scale = np.minimum(1.0, max_step_rad / np.maximum(norm, 1e-30))
        q[active] = np.clip(q[active] - step * scale[:, None], lower, upper)
    return q, val, conv


def project(
    evaluator: Any,
    q: np.ndarray,
    level: float,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    tol: float = 1e-6,
    max_iter: int = 40,
    max_step_rad: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton-project ``q`` (B, n) onto {Γ = level} inside the box; returns (q, Γ, converged).

    ``tol`` is in model units; ``max_step_rad`` caps the norm of one step (rad). Rows whose
    gradient vanishes or that do not reach |Γ − level| ≤ tol in ``max_iter`` steps are flagged
    not converged (their q is the last iterate). Exported MLPs run the coarse iterations in
    float32 (to |Γ − L| ≤ 1e-4 (1 + |L|)) and finish in float64: the returned Γ and the
    tolerance are float64.
    """
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    q = np.array(q, dtype=np.float64, copy=True)
    twin = _float32_twin(evaluator)
    if twin is not None and max_iter > 4:
        coarse = max(tol, 1e-4 * (1.0 + abs(level)))
        q32, _, ok32 = _newton(twin, q.astype(np.float32), level, lower.astype(np.float32),
                               upper.astype(np.float32), coarse, max_iter - 4, max_step_rad)
        q = q32.astype(np.float64)
        out_q, out_v, out_c = q, np.full(len(q), np.nan), np.zeros(len(q), dtype=bool)
        idx = np.flatnonzero(ok32)
        if idx.size:
            qf, vf, cf = _newton(evaluator, q[idx], level, lower, upper, tol, 4, max_step_rad)
            out_q[idx], out_v[idx], out_c[idx] = qf, vf, cf
        return out_q, out_v, out_c
    return _newton(evaluator, q, level, lower, upper, tol, max_iter, max_step_rad)


def coverage(
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    bins: int = 10,
    cell_bins: int = 4,
    max_points: int = 5000,
    seed: int = 0,
) -> dict[str, Any]:
    """How well ``q`` (N, n) covers the joint box, in coordinates u = (q − lower)/(upper − lower).

    Returns per-joint std of u (uniform on [0, 1]: 0.289) and fraction of ``bins`` bins occupied;
    ``occupied_cells``: distinct cells of a ``cell_bins``ⁿ grid holding a point (and the total);
    nearest-neighbour distance in u (median, p90) over a random subsample of ≤ ``max_points``
    points (smaller = denser; compare only at equal subsample sizes).
    """
    n_pts = int(q.shape[0])
    if n_pts == 0:
        return {"points": 0}
    span = np.asarray(upper) - np.asarray(lower)
    u = np.clip((q - lower) / span, 0.0, 1.0)
    idx = np.minimum((u * bins).astype(np.int64), bins - 1)
    occ = [len(np.unique(idx[:, j])) / bins for j in range(u.shape[1])]
    cidx = np.minimum((u * cell_bins).astype(np.int64), cell_bins - 1)
    cells = len(np.unique(cidx, axis=0))
    out: dict[str, Any] = {
        "points": n_pts,
        "per_joint_std": [float(s) for s in u.std(axis=0)],
        "per_joint_bins_occupied": [float(o) for o in occ],
        "bins": bins,
        "occupied_cells": int(cells),
        "cells": int(cell_bins ** u.shape[1]),
        "cell_bins": cell_bins,
    }
    if n_pts >= 2:
        from scipy.spatial import cKDTree

        rng = np.random.default_rng(seed)
        sub = u[rng.choice(n_pts, size=min(n_pts, max_points), replace=False)]
        d, _ = cKDTree(sub).query(sub, k=2)
        out["nn_distance_subsample"] = len(sub)
        out["nn_distance_median"] = float(np.median(d[:, 1]))
        out["nn_distance_p90"] = float(np.percentile(d[:, 1], 90))
    return out


def sample_level_set(
    evaluator: Any,
    lower: Any,
    upper: Any,
    level: float,
    n: int,
    seed: int | np.random.SeedSequence = 0,
    *,
    spread: bool = True,
    spread_fraction: float = 0.3,
    walk_steps: int = 6,
    walk_step: float = 0.03,
    tol: float = 1e-6,
    max_iter: int = 40,
    max_step_rad: float = 0.5,
    batch: int = 4096,
    max_seeds: int | None = None,
    seeds: np.ndarray | None = None,
    shell_pool: int = 8,
) -> LevelSetSample:
    """Sample ``n`` points of {Γ = level} inside [lower, upper] (rad).

    Args:
        evaluator: generic Γ evaluator (see module docstring).
        lower, upper: (n_joints,) joint limits, rad.
        level: the level L (model units: logit for classification models, m for distance ones).
        n: number of points wanted. Fewer come back only when ``max_seeds`` seeds (default
            ``50 n``) do not converge often enough (e.g. a level outside the range of Γ).
        seed: an int or a SeedSequence; the sample is a deterministic function of it.
        spread: replace ``spread_fraction`` of the points by tangent random walks of
            ``walk_steps`` steps, each of ``walk_step`` × (joint range) per joint (rad), started
            from projected points chosen with weights ∝ their nearest-neighbour distance.
        tol: convergence tolerance on |Γ − L| (model units).
        max_iter, max_step_rad: Newton iterations and the cap on one step's norm (rad).
        batch: seeds projected per round.
        seeds: optional (S, n_joints) start configurations used instead of uniform draws.
        shell_pool: draw ``shell_pool`` × batch uniform candidates per round and project the
            ``batch`` with the smallest |Γ − L| (a thin shell around the set: uniform points in
            a shell are spread over the set with density ∝ 1/‖∇Γ‖, and converge in a few
            Newton steps). 1 projects plain uniform seeds.
    """
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if not np.isfinite(level):
        raise ValueError(f"level must be finite, got {level}")
    if not 0.0 <= spread_fraction < 1.0:
        raise ValueError("spread_fraction must be in [0, 1)")
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    rng = np.random.default_rng(ss)
    dim = lo.size
    n_walk = round(n * spread_fraction) if spread else 0
    n_proj = n - n_walk
    budget = 50 * n if max_seeds is None else max_seeds
    qs: list[np.ndarray] = []
    vs: list[np.ndarray] = []
    si: list[np.ndarray] = []
    got = drawn = n_conv = 0
    rate = 0.9 if (shell_pool > 1 or seeds is not None) else 0.5  # expected convergence
    while got < n_proj and drawn < budget:
        m = min(batch, budget - drawn, max(64, math.ceil(1.1 * (n_proj - got) / rate)))
        if seeds is not None:
            take = np.arange(drawn, drawn + m) % len(seeds)
            q0 = np.asarray(seeds, dtype=np.float64)[take]
        elif shell_pool > 1:
            cand = lo + rng.random((m * shell_pool, dim)) * (hi - lo)
            twin = _float32_twin(evaluator)
            r = np.abs(value_only(twin or evaluator, cand) - level)
            q0 = cand[np.sort(np.argpartition(r, m - 1)[:m])]
        else:
            q0 = lo + rng.random((m, dim)) * (hi - lo)
        qp, vp, ok = project(evaluator, q0, level, lo, hi, tol=tol, max_iter=max_iter,
                             max_step_rad=max_step_rad)
        n_conv += int(ok.sum())
        k = np.flatnonzero(ok)[: n_proj - got]
        qs.append(qp[k])
        vs.append(vp[k])
        si.append(drawn + k)
        got += k.size
        drawn += m
        rate = max(n_conv / drawn, 0.02)
    q = np.concatenate(qs) if qs else np.empty((0, dim))
    v = np.concatenate(vs) if vs else np.empty(0)
    sidx = np.concatenate(si) if si else np.empty(0, dtype=np.int64)
    is_spread = np.zeros(len(q), dtype=bool)
    if n_walk and len(q):
        qw, vw, sw = _spread(evaluator, q, sidx, lo, hi, level, n_walk, rng, walk_steps=walk_steps,
                             walk_step=walk_step, tol=tol, max_iter=max_iter,
                             max_step_rad=max_step_rad)
        q = np.concatenate([q, qw])
        v = np.concatenate([v, vw])
        sidx = np.concatenate([sidx, sw])
        is_spread = np.concatenate([is_spread, np.ones(len(qw), dtype=bool)])
    cov = coverage(q, lo, hi, seed=int(rng.integers(2**31)))
    return LevelSetSample(q=q, value=v, residual=v - level, seed_index=sidx, spread=is_spread,
                          level=float(level), tol=float(tol), n_seeds=int(drawn),
                          n_converged=int(n_conv), coverage=cov)


def _spread(
    evaluator: Any,
    q: np.ndarray,
    sidx: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    level: float,
    m: int,
    rng: np.random.Generator,
    *,
    walk_steps: int,
    walk_step: float,
    tol: float,
    max_iter: int,
    max_step_rad: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``m`` tangent random walks on the level set starting from (sparse-biased) points of q."""
    span = hi - lo
    if len(q) >= 3:
        from scipy.spatial import cKDTree

        u = (q - lo) / span
        d, _ = cKDTree(u).query(u, k=min(3, len(u)))
        w = d[:, -1] + 1e-12
        start = rng.choice(len(q), size=m, p=w / w.sum())
    else:
        start = rng.integers(0, len(q), size=m)
    # The walk itself runs at the coarse tolerance (in float32 for exported MLPs); the end
    # points are then projected at full precision. A rejected move keeps the previous point;
    # an end point that fails the final projection falls back to its (converged) start.
    twin = _float32_twin(evaluator)
    walker = twin if twin is not None else evaluator
    coarse = max(tol, 1e-4 * (1.0 + abs(level))) if twin is not None else tol
    wlo = lo.astype(np.float32) if twin is not None else lo
    whi = hi.astype(np.float32) if twin is not None else hi
    cur = q[start].astype(wlo.dtype)
    for _ in range(walk_steps):
        _, g = value_and_gradient(walker, cur)
        d = (rng.standard_normal(cur.shape) * span * walk_step).astype(cur.dtype)
        g2 = np.maximum(np.einsum("ij,ij->i", g, g), 1e-30)
        d -= (np.einsum("ij,ij->i", d, g) / g2)[:, None] * g  # tangent to the level set
        prop, _, ok = _newton(walker, cur + d, level, wlo, whi, coarse, max_iter // 2 or 1,
                              max_step_rad)
        cur[ok] = prop[ok]
    fin, _, ok = project(evaluator, cur.astype(np.float64), level, lo, hi, tol=tol,
                         max_iter=max_iter, max_step_rad=max_step_rad)
    cur = np.where(ok[:, None], fin, q[start])
    v, _ = value_and_gradient(evaluator, cur)
    return cur, v, sidx[start]

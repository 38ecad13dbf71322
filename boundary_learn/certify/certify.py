"""Certify a learned self-collision boundary on its level sets, against exact geometry.

:func:`certify` answers what an ECBF relies on — where the level set {Γ = ε} lies in the true
configuration space:

* **level-set statistics** at the requested level(s): N points of {Γ = L} (fresh seeds), how
  many truly collide (mesh BVH) with a one-sided 95 % Clopper–Pearson upper bound, and the
  percentiles p1/p10/p50/p90 of the true signed distance (convex hulls, metres), plus coverage
  diagnostics of the sample;
* the **certified margin ε\\***: the smallest level tried whose level set has zero colliding
  points among N fresh samples. Search: bracket upwards from a colliding level, bisect with
  ``n_search`` points per level (a level is rejected at its first colliding point), then verify
  the result on N fresh points — stepping up (doubling steps) until a verification passes,
  then bisecting that last step again with N points per level;
* **accuracy on independent data** at Γ = L and at ε\\*: fresh uniform configurations and a fresh
  near-boundary set (|d| ≤ ``near_band_m``, built like the boundary sampler: bisection between
  collided and free configurations, Gaussian perturbations), all labelled exactly.

Levels are in model units (logit difference for classification models, metres for distance
models). Nothing here imports torch.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn._version import __version__
from boundary_learn.certify.labels import as_labeler
from boundary_learn.certify.levelset import coverage, sample_level_set, value_and_gradient
from boundary_learn.certify.stats import clopper_pearson_upper, distance_percentiles
from boundary_learn.errors import ConfigError

Progress = Callable[[str, int, int], None]

# Stream tags of SeedSequence([seed, tag, k]): every stage draws from its own fresh stream.
_TAG_STATS, _TAG_PROBE, _TAG_VERIFY, _TAG_UNIFORM, _TAG_NEAR, _TAG_SCALE = 11, 12, 13, 14, 15, 16


@dataclass
class LevelStats:
    """Exact-geometry statistics of N sampled points of one level set {Γ = level}.

    Distances are metres; ``colliding_ub95`` is the one-sided 95 % Clopper–Pearson upper bound
    on the colliding fraction of the level set (as sampled).
    """

    level: float
    n: int
    colliding: int
    colliding_fraction: float
    colliding_ub95: float
    distance_percentiles_m: dict[str, float | None]
    distance_min_m: float | None
    coverage: dict[str, Any]
    seeds: int
    converged_fraction: float
    spread_points: int
    max_abs_residual: float
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Certification:
    """Result of :func:`certify` (``to_dict()`` is JSON-able; see module docstring)."""

    level_set: LevelStats
    margin: float | None
    margin_stats: LevelStats | None
    other_levels: list[LevelStats]
    search: list[dict[str, Any]]
    accuracy: dict[str, Any]
    config: dict[str, Any]
    model: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    toolkit_version: str = __version__

    def to_dict(self) -> dict[str, Any]:
        out = {
            "margin": self.margin,
            "level_set": self.level_set.to_dict(),
            "margin_stats": self.margin_stats.to_dict() if self.margin_stats else None,
            "other_levels": [s.to_dict() for s in self.other_levels],
            "search": self.search,
            "accuracy": self.accuracy,
            "config": self.config,
            "model": self.model,
            "seconds": self.seconds,
            "toolkit_version": self.toolkit_version,
        }
        return json.loads(json.dumps(out, default=_plain))


def _plain(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def model_digest(meta: dict[str, Any]) -> str:
    """SHA-256 over a model file's array digests: identifies the weights that were certified."""
    return hashlib.sha256(
        json.dumps(meta.get("array_sha256", {}), sort_keys=True).encode()
    ).hexdigest()


class _Run:
    """State shared by the stages of one certification."""

    def __init__(self, evaluator: Any, labeler: Any, lower: np.ndarray, upper: np.ndarray,
                 seed: int, chunk: int, sample_kw: dict[str, Any],
                 progress: Progress | None) -> None:
        self.ev, self.lab, self.lo, self.hi = evaluator, labeler, lower, upper
        self.seed, self.chunk, self.kw, self.progress = seed, chunk, sample_kw, progress
        self.counter = 0

    def _ss(self, tag: int) -> np.random.SeedSequence:
        self.counter += 1
        return np.random.SeedSequence([self.seed, tag, self.counter])

    def _report(self, what: str, done: int, total: int) -> None:
        if self.progress is not None:
            self.progress(what, done, total)

    def level(self, level: float, n: int, tag: int, *, early_stop: bool, distances: bool,
              what: str) -> tuple[LevelStats, bool]:
        """Sample n points of {Γ = level} in chunks (fresh seeds) and label them exactly.

        With ``early_stop`` stops at the first chunk holding a colliding point (then the stats
        cover only the chunks done). Returns (stats, stopped_early).
        """
        t0 = time.perf_counter()
        ss = self._ss(tag)
        qs: list[np.ndarray] = []
        vs: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        dists: list[np.ndarray] = []
        seeds = conv = spread = 0
        done = 0
        stopped = False
        children = ss.spawn(-(-n // self.chunk))
        self._report(what, 0, n)
        for child in children:
            m = min(self.chunk, n - done)
            s = sample_level_set(self.ev, self.lo, self.hi, level, m, child, **self.kw)
            seeds += s.n_seeds
            conv += s.n_converged
            spread += int(s.spread.sum())
            col = self.lab.collided(s.q)
            qs.append(s.q)
            vs.append(s.value)
            cols.append(col)
            if distances:
                dists.append(self.lab(s.q).distance if len(s.q) else np.zeros(0))
            done += m
            self._report(what, done, n)
            if len(s) < m:  # the level set is (nearly) empty: seeds stopped converging
                break
            if early_stop and col.any():
                stopped = True
                break
        q = np.concatenate(qs)
        v = np.concatenate(vs)
        col = np.concatenate(cols)
        d = np.concatenate(dists) if dists else np.zeros(0)
        k, nn = int(col.sum()), len(col)
        stats = LevelStats(
            level=float(level), n=nn, colliding=k,
            colliding_fraction=k / nn if nn else 0.0,
            colliding_ub95=clopper_pearson_upper(k, nn),
            distance_percentiles_m=distance_percentiles(d),
            distance_min_m=float(d.min()) if d.size else None,
            coverage=coverage(q, self.lo, self.hi, seed=self.seed),
            seeds=seeds, converged_fraction=conv / seeds if seeds else 0.0,
            spread_points=spread,
            max_abs_residual=float(np.abs(v - level).max()) if v.size else 0.0,
            seconds=time.perf_counter() - t0,
        )
        return stats, stopped


def _accuracy(ev: Any, q: np.ndarray, collided: np.ndarray, levels: dict[str, float | None],
              distance: np.ndarray | None = None) -> dict[str, Any]:
    """Accuracy, FNR, FPR at each level; with the rows' true ``distance`` (m) also the free
    space refused there (:func:`~boundary_learn.training.metrics.free_space_rejected`)."""
    from boundary_learn.training.metrics import free_space_rejected

    v, _ = value_and_gradient(ev, q) if len(q) else (np.zeros(0), None)
    out: dict[str, Any] = {"rows": len(q), "collided": int(collided.sum())}
    for name, lev in levels.items():
        if lev is None or not len(q):
            continue
        free_pred = v > lev
        fn = int((free_pred & collided).sum())
        fp = int((~free_pred & ~collided).sum())
        n_col, n_free = int(collided.sum()), int((~collided).sum())
        out[name] = {
            "level": float(lev),
            "accuracy": float(np.mean(free_pred == ~collided)),
            "fnr": fn / n_col if n_col else 0.0,
            "fpr": fp / n_free if n_free else 0.0,
            "false_negatives": fn,
        }
        if distance is not None:
            out[name]["free_space"] = free_space_rejected(v, collided, distance, float(lev))
    return out


def near_boundary_set(labeler: Any, lower: np.ndarray, upper: np.ndarray, n: int,
                      rng: np.random.Generator, *, band_m: float = 0.02,
                      sigmas: Sequence[float] = (0.02, 0.05, 0.1), bisection_steps: int = 12,
                      per_boundary: int = 8, batch: int = 4096, max_rounds: int = 200,
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up to n exactly-labelled configurations with |true distance| ≤ ``band_m`` (m).

    As the boundary sampler of :mod:`boundary_learn.sampling.self_collision`: bisect segments
    between collided and free uniform configurations to the boundary, perturb (σ in rad), label,
    keep the band. Returns (q, collided, distance).
    """
    qs, cs, ds = [], [], []
    got = 0
    sig = np.asarray(sigmas, dtype=np.float64)
    for _ in range(max_rounds):
        if got >= n:
            break
        qu = lower + rng.random((batch, lower.size)) * (upper - lower)
        cu = labeler.collided(qu)
        if cu.all() or not cu.any():
            continue
        hi_q = qu[cu]
        lo_q = qu[~cu][rng.integers(0, int((~cu).sum()), size=len(hi_q))]
        for _ in range(bisection_steps):
            mid = 0.5 * (lo_q + hi_q)
            cm = labeler.collided(mid)
            hi_q = np.where(cm[:, None], mid, hi_q)
            lo_q = np.where(cm[:, None], lo_q, mid)
        base = np.repeat(lo_q, per_boundary, axis=0)
        s = sig[rng.integers(0, len(sig), size=len(base))]
        qp = np.clip(base + rng.standard_normal(base.shape) * s[:, None], lower, upper)
        lab = labeler(qp)
        keep = np.abs(lab.distance) <= band_m
        k = min(int(keep.sum()), n - got)
        idx = np.flatnonzero(keep)[:k]
        qs.append(qp[idx])
        cs.append(lab.collided[idx])
        ds.append(lab.distance[idx])
        got += k
    if not qs:
        return np.zeros((0, lower.size)), np.zeros(0, dtype=bool), np.zeros(0)
    return np.concatenate(qs), np.concatenate(cs), np.concatenate(ds)


def certify(
    evaluator: Any,
    robot_or_labeler: Any,
    *,
    level: float | None = None,
    n: int = 100_000,
    seed: int = 0,
    other_levels: Sequence[float] | None = None,
    search: bool = True,
    n_search: int | None = None,
    resolution: float | None = None,
    lower: Any = None,
    upper: Any = None,
    chunk: int = 5000,
    n_uniform: int = 100_000,
    n_near: int = 20_000,
    near_band_m: float = 0.02,
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
    tol: float = 1e-6,
    spread: bool = True,
    max_expand: int = 12,
    progress: Progress | None = None,
) -> Certification:
    """Certify ``evaluator``'s level sets against exact labels.

    Args:
        evaluator: Γ evaluator (an SCAModel, or anything :func:`sample_level_set` takes) with
            ``lower``/``upper`` joint limits unless given.
        robot_or_labeler: the RobotModel (exact python-fcl labels) or a labeler callable
            ``q -> ExactLabels | (collided, distance)`` (metres).
        level: the level whose statistics are reported as ``level_set`` (default 0).
        n: level-set points per reported level and for the verification of ε\\*.
        seed: master seed; every level sample and test set uses its own fresh stream.
        other_levels: further levels to report (default: the model's old zero-FNR margin
            ``metrics.zero_fnr_margin`` when it has one).
        search: search the certified margin ε\\*.
        n_search: points per level during the bisection (default min(n, 20 000)).
        resolution: bisection stops at this bracket width (model units; default 2 % of the
            upper end, at least 1e-4).
        chunk: points per sampling/labelling chunk; n_uniform, n_near: sizes of the independent
            uniform and near-boundary (|d| ≤ ``near_band_m`` m) test sets (0 skips them).
        workers: labelling processes (robot labels only).
        backend, ray_address: where robot labels are computed: ``"local"`` (process pool) or
            ``"ray"`` (Ray tasks on the cluster at ``ray_address``, or a private local Ray);
            the labels, and so the certification, are the same.
        tol: |Γ − L| tolerance of level-set points (model units).
        progress: optional ``progress(stage, done, total)`` callback.
    """
    t0 = time.perf_counter()
    lev0 = 0.0 if level is None else float(level)
    if not math.isfinite(lev0):
        raise ConfigError(f"--level must be a finite number, got {level}")
    if n <= 0:
        raise ConfigError(f"--n must be a positive number of level-set points, got {n}")
    if n_uniform < 0 or n_near < 0 or chunk <= 0:
        raise ConfigError("test-set sizes must be >= 0 and chunk > 0")
    if not all(math.isfinite(float(x)) for x in other_levels or ()):
        raise ConfigError("other levels must be finite numbers")
    lo = np.asarray(evaluator.lower if lower is None else lower, dtype=np.float64)
    hi = np.asarray(evaluator.upper if upper is None else upper, dtype=np.float64)
    labeler = as_labeler(robot_or_labeler, workers=workers, backend=backend,
                         address=ray_address)
    kw = {"spread": spread, "tol": tol, "max_iter": 30}
    run = _Run(evaluator, labeler, lo, hi, seed, min(chunk, n), kw, progress)
    old_margin = getattr(evaluator, "metrics", {}).get("zero_fnr_margin")
    if other_levels is None:
        others = [float(old_margin)] if old_margin is not None else []
    else:
        others = [float(x) for x in other_levels]
    others = [x for x in others if x != lev0]

    main, _ = run.level(lev0, n, _TAG_STATS, early_stop=False, distances=True,
                        what=f"level set Γ = {lev0:.4g}")
    other_stats = [run.level(x, n, _TAG_STATS, early_stop=False, distances=True,
                             what=f"level set Γ = {x:.4g}")[0] for x in others]

    trials: list[dict[str, Any]] = []
    margin: float | None = None
    margin_stats: LevelStats | None = None
    if search:
        margin, margin_stats = _search(run, main, other_stats, n, n_search, resolution,
                                       max_expand, trials, old_margin)

    accuracy: dict[str, Any] = {}
    at = {"at_level": lev0, "at_margin": margin}
    if old_margin is not None:
        at["at_old_margin"] = float(old_margin)
    if n_uniform:
        rng = np.random.default_rng(np.random.SeedSequence([seed, _TAG_UNIFORM]))
        qu = lo + rng.random((n_uniform, lo.size)) * (hi - lo)
        run._report("uniform test set", 0, n_uniform)
        lu = labeler(qu)  # collision + true signed distance: the free space refused, by band
        run._report("uniform test set", n_uniform, n_uniform)
        accuracy["uniform"] = _accuracy(evaluator, qu, lu.collided, at, lu.distance)
    if n_near:
        rng = np.random.default_rng(np.random.SeedSequence([seed, _TAG_NEAR]))
        run._report("near-boundary test set", 0, n_near)
        qn, cn, _ = near_boundary_set(labeler, lo, hi, n_near, rng, band_m=near_band_m)
        run._report("near-boundary test set", n_near, n_near)
        accuracy["near_boundary"] = {"band_m": near_band_m, **_accuracy(evaluator, qn, cn, at)}

    model: dict[str, Any] = {}
    meta = getattr(evaluator, "meta", None)
    if isinstance(meta, dict):
        model = {"kind": meta.get("kind"), "form": meta.get("form"),
                 "units": meta.get("units", {}).get("output"),
                 "robot": meta.get("robot", {}).get("name"),
                 "urdf_sha256": meta.get("robot", {}).get("urdf_sha256"),
                 "arrays_sha256": model_digest(meta)}
        if getattr(evaluator, "path", None) is not None:
            model["file"] = Path(evaluator.path).name
    if labeler is not robot_or_labeler and hasattr(labeler, "close"):
        labeler.close()  # a Ray session this call opened (an exception leaves it to atexit)
    config = {"level": lev0, "n": n, "seed": seed, "n_search": n_search or min(n, 20_000),
              "resolution": resolution, "chunk": run.chunk, "tol": tol, "spread": spread,
              "n_uniform": n_uniform, "n_near": n_near, "near_band_m": near_band_m,
              "labelling_backend": backend,
              "labels": {"collided": "mesh BVH (python-fcl)",
                         "distance": "convex hulls, signed (m)"},
              "confidence_bound": "one-sided 95 % Clopper–Pearson"}
    return Certification(level_set=main, margin=margin, margin_stats=margin_stats,
                         other_levels=other_stats, search=trials, accuracy=accuracy,
                         config=config, model=model, seconds=time.perf_counter() - t0)


def _search(run: _Run, main: LevelStats, others: list[LevelStats], n: int,
            n_search: int | None, resolution: float | None, max_expand: int,
            trials: list[dict[str, Any]], old_margin: Any
            ) -> tuple[float | None, LevelStats | None]:
    """Bracket + bisection for ε\\*, then verification on n fresh points (see module doc)."""
    ns = min(n, 20_000) if n_search is None else max(1, int(n_search))

    def probe(x: float, m: int, tag: int, stage: str) -> tuple[bool, LevelStats]:
        st, _ = run.level(x, m, tag, early_stop=True, distances=stage.startswith("verify"),
                          what=f"ε* {stage} Γ = {x:.4g}")
        ok = st.colliding == 0 and st.n >= m
        trials.append({"level": x, "n": st.n, "colliding": st.colliding, "passed": ok,
                       "stage": stage})
        return ok, st

    # Known points: levels with collisions (lower bounds) and without (candidates).
    known = [main, *others]
    fails = [s.level for s in known if s.colliding > 0 or s.n < n]
    passes = [s.level for s in known if s.colliding == 0 and s.n >= n]
    for s in known:
        trials.append({"level": s.level, "n": s.n, "colliding": s.colliding,
                       "passed": s.colliding == 0 and s.n >= n, "stage": "reported"})
    scale = _scale(run, old_margin)
    lo_b: float | None = max(fails) if fails else None
    hi_b: float | None = min([p for p in passes if lo_b is None or p > lo_b], default=None)
    if lo_b is None and hi_b is not None:
        # even the lowest reported level is clean: search downwards for a colliding level
        step = scale
        for _ in range(max_expand):
            x = hi_b - step
            ok, _ = probe(x, ns, _TAG_PROBE, "bracket")
            if not ok:
                lo_b = x
                break
            hi_b = x
            step *= 2
    elif lo_b is not None and hi_b is None:
        step = scale
        for _ in range(max_expand):
            x = lo_b + step
            ok, st = probe(x, ns, _TAG_PROBE, "bracket")
            if ok:
                hi_b = x
                break
            if st.n == 0:  # past the top of Γ: no level set to certify
                return None, None
            lo_b = x
            step *= 2
    if lo_b is None or hi_b is None:
        return None, None
    lo, hi = lo_b, hi_b
    res = resolution if resolution is not None else max(0.02 * abs(hi), 1e-4)
    while hi - lo > res:
        mid = 0.5 * (lo + hi)
        ok, _ = probe(mid, ns, _TAG_PROBE, "bisect")
        if ok:
            hi = mid
        else:
            lo = mid
    # Verify on n fresh points; on a failure step up (doubling steps) until one passes, then
    # bisect the last step again with n points per level, so ε* stays within res of a failure.
    step = res
    last_fail: float | None = None
    for _ in range(max_expand):
        ok, st = probe(hi, n, _TAG_VERIFY, "verify")
        if ok:
            break
        if st.n == 0:
            return None, None
        last_fail = hi
        hi += step
        step *= 2
    else:
        return None, None
    best = st
    if last_fail is not None:
        lo = last_fail
        while hi - lo > res:
            mid = 0.5 * (lo + hi)
            ok, st = probe(mid, n, _TAG_VERIFY, "verify-bisect")
            if ok:
                hi, best = mid, st
            else:
                lo = mid
    return hi, best


def _scale(run: _Run, old_margin: Any) -> float:
    """A first bracket step (model units): the old margin, else 10 % of Γ's spread."""
    if old_margin is not None and float(old_margin) > 0:
        return float(old_margin)
    rng = np.random.default_rng(np.random.SeedSequence([run.seed, _TAG_SCALE]))
    q = run.lo + rng.random((2000, run.lo.size)) * (run.hi - run.lo)
    v, _ = value_and_gradient(run.ev, q)
    s = float(np.std(v))
    return 0.1 * s if s > 0 else 1.0


def write_certification(path: str | Path, cert: Certification | dict[str, Any],
                        out: str | Path | None = None) -> Path:
    """Store ``cert`` under ``certification`` in the model file's metadata, atomically.

    The file is rewritten with :func:`~boundary_learn.export.modelfile.write_model_file` into a
    temporary file in the target's folder, then renamed over the target (``os.replace``): ``path``
    itself, or ``out`` (a certified copy; ``path`` is left as it is). Refuses (ModelFileError)
    when the file's weights are not the ones that were certified.
    """
    from boundary_learn.export.modelfile import ModelFileError, read_model_file, write_model_file

    p = Path(path)
    d = cert.to_dict() if isinstance(cert, Certification) else dict(cert)
    meta, arrays = read_model_file(p)
    want = d.get("model", {}).get("arrays_sha256")
    if want is not None and want != model_digest(meta):
        raise ModelFileError(
            f"{p}: the file's weights changed since they were certified; certify it again"
        )
    meta["certification"] = d
    target = Path(out) if out is not None else p
    tmp = target.with_name(f".{target.name}.certify-{os.getpid()}.npz")
    try:
        write_model_file(tmp, arrays, meta)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target

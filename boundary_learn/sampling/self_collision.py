"""Self-collision datasets: uniform and boundary-focused samplers over exact FCL labels.

Rows: ``q`` (n, rad), ``collided`` (bool, any allowed pair in contact over the ``geometry``
model), ``min_distance`` (m, signed minimum distance over allowed pairs between convex hulls of
the link collision geometry — negative is penetration depth; NaN when not computed).

Strategies
----------
``uniform``
    q uniform within the joint limits.
``boundary`` (after Koptev, Figueroa, Billard 2021)
    Balanced classes, most free samples close to collision. Per shard: draw uniform candidates;
    pair each collided one with a free one and bisect the segment to a boundary configuration;
    sample Gaussian perturbations around the boundary points; fill three quotas —
    collided (``collided_fraction``), free within ``near_band_m`` of collision
    (``near_fraction_of_free`` of the free rows), and free uniform samples (the rest).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from boundary_learn.dataset.store import DatasetWriter
from boundary_learn.dataset.summary import summarize
from boundary_learn.errors import ConfigError
from boundary_learn.robot.model import RobotModel, RobotSpec
from boundary_learn.sampling.backends import check_backend, check_same_robot, map_shards
from boundary_learn.sampling.labeler import Geometry, SelfCollisionLabeler

Strategy = Literal["uniform", "boundary"]



@dataclass(frozen=True)
class SelfCollisionSamplerConfig:
    """What determines a self-collision dataset (copied into its manifest).

    Attributes:
        n: number of configurations (rows).
        strategy: ``"uniform"`` or ``"boundary"``.
        seed: master seed; shard i uses ``SeedSequence([seed, i])``.
        shard_size: rows per shard (the unit of atomic writing and resuming).
        geometry: geometry of the ``collided`` label: ``"mesh"`` (BVH over the URDF meshes) or
            ``"convex"`` (hulls).
        distances: compute ``min_distance`` for every row (always on for ``boundary``).
        collided_fraction: boundary — fraction of rows in collision.
        near_fraction_of_free: boundary — fraction of the free rows within ``near_band_m``.
        near_band_m: boundary — (low, high) signed distance band of "near" free rows, metres.
        bisection_steps: boundary — bisection iterations per collided/free segment.
        perturb_sigma_rad: boundary — standard deviations (rad) of the perturbations around
            boundary configurations; each perturbation draws one of them.
        perturbations_per_boundary: boundary — perturbations drawn per boundary point.
    """

    n: int = 1_000_000
    strategy: Strategy = "uniform"
    seed: int = 0
    shard_size: int = 10_000
    geometry: Geometry = "mesh"
    distances: bool = False
    collided_fraction: float = 0.5
    near_fraction_of_free: float = 0.7
    near_band_m: tuple[float, float] = (0.001, 0.05)
    bisection_steps: int = 12
    perturb_sigma_rad: tuple[float, ...] = (0.02, 0.05, 0.1)
    perturbations_per_boundary: int = 8

    def validate(self) -> None:
        if self.n <= 0:
            raise ConfigError(f"--n must be a positive number of configurations, got {self.n}")
        if self.seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {self.seed}")
        if self.shard_size <= 0:
            raise ConfigError(f"--shard-size must be positive, got {self.shard_size}")
        if self.strategy not in ("uniform", "boundary"):
            raise ConfigError(
                f"unknown strategy {self.strategy!r}: use --strategy uniform or boundary"
            )
        if not 0.0 < self.collided_fraction < 1.0:
            raise ConfigError(
                f"--collided-fraction must be in (0, 1), got {self.collided_fraction}"
            )
        if not 0.0 <= self.near_fraction_of_free <= 1.0:
            raise ConfigError(
                f"--near-fraction must be in [0, 1], got {self.near_fraction_of_free}"
            )
        lo, hi = self.near_band_m
        if not 0.0 <= lo < hi:
            raise ConfigError(
                f"near band must satisfy 0 <= --near-low < --near-high, got low {lo} m, "
                f"high {hi} m"
            )
        if self.bisection_steps < 1 or self.perturbations_per_boundary < 1:
            raise ConfigError("bisection steps and perturbations per boundary must be >= 1")
        if not self.perturb_sigma_rad or min(self.perturb_sigma_rad) <= 0:
            raise ConfigError("perturbation sigmas must be positive")

    @property
    def n_shards(self) -> int:
        return -(-self.n // self.shard_size)

    def estimated_bytes(self, n_joints: int) -> int:
        """Size of the finished dataset on disk (rows × row size + shard headers + manifest)."""
        row = 8 * n_joints + 1 + 8
        return self.n * row + self.n_shards * 300 + 4096

    def shard_rows(self, index: int) -> int:
        return min(self.shard_size, self.n - index * self.shard_size)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["near_band_m"] = list(self.near_band_m)
        d["perturb_sigma_rad"] = list(self.perturb_sigma_rad)
        d["distance_geometry"] = "convex"
        return d


FIELDS_TEMPLATE: list[dict[str, Any]] = [
    {"name": "q", "dtype": "<f8", "shape": None, "unit": "rad"},
    {"name": "collided", "dtype": "|b1", "shape": [], "unit": "bool"},
    {"name": "min_distance", "dtype": "<f8", "shape": [], "unit": "m"},
]


def fields_for(robot: RobotModel) -> list[dict[str, Any]]:
    out = [dict(f) for f in FIELDS_TEMPLATE]
    out[0]["shape"] = [robot.n_joints]
    return out


@dataclass
class _Context:
    robot: RobotModel
    config: SelfCollisionSamplerConfig
    label: SelfCollisionLabeler
    dist: SelfCollisionLabeler | None


def _init_context(spec: RobotSpec, config: SelfCollisionSamplerConfig,
                  expected_robot: dict[str, Any] | None = None) -> _Context:
    robot = RobotModel(spec)
    check_same_robot(robot, expected_robot)
    label = SelfCollisionLabeler(robot, config.geometry)
    need_dist = config.distances or config.strategy == "boundary"
    dist = None
    if need_dist:
        dist = label if config.geometry == "convex" else SelfCollisionLabeler(robot, "convex")
    return _Context(robot, config, label, dist)


def generate_shard(ctx: _Context, index: int) -> dict[str, np.ndarray]:
    """Rows of shard ``index`` (deterministic in ``(config, index)``)."""
    cfg = ctx.config
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, index]))
    m = cfg.shard_rows(index)
    if cfg.strategy == "uniform":
        q = ctx.robot.sample_uniform(rng, m)
        col = ctx.label.collided(q)
        d = ctx.dist.min_distance(q) if ctx.dist is not None else np.full(m, np.nan)
        return {"q": q, "collided": col, "min_distance": d}
    return _boundary_shard(ctx, rng, m)


def _boundary_shard(ctx: _Context, rng: np.random.Generator, m: int) -> dict[str, np.ndarray]:
    cfg, robot = ctx.config, ctx.robot
    assert ctx.dist is not None
    n_col = round(m * cfg.collided_fraction)
    n_free = m - n_col
    n_near = round(n_free * cfg.near_fraction_of_free)
    n_far = n_free - n_near
    lo_b, hi_b = cfg.near_band_m
    buckets: dict[str, list[np.ndarray]] = {"col": [], "near": [], "far": []}
    dists: dict[str, list[np.ndarray]] = {"col": [], "near": [], "far": []}
    need = {"col": n_col, "near": n_near, "far": n_far}
    have = dict.fromkeys(need, 0)

    def add(key: str, q: np.ndarray, d: np.ndarray) -> None:
        k = min(len(q), need[key] - have[key])
        if k > 0:
            buckets[key].append(q[:k])
            dists[key].append(d[:k])
            have[key] += k

    sigmas = np.asarray(cfg.perturb_sigma_rad)
    batch = 2048
    seen_col = seen_free = 0
    for it in range(10_000):
        if all(have[k] >= need[k] for k in need):
            break
        qu = robot.sample_uniform(rng, batch)
        cu = ctx.label.collided(qu)
        free, col = qu[~cu], qu[cu]
        seen_col, seen_free = seen_col + len(col), seen_free + len(free)
        if it == 24 and (seen_col == 0 or seen_free == 0):
            which = "collided" if seen_col == 0 else "free"
            raise ConfigError(
                f"--strategy boundary: not one {which} configuration in {25 * batch:,} uniform "
                f"samples of {robot.name} — there is no boundary to focus on; check the "
                "allowed pairs (`boundary-learn robot info`) or use --strategy uniform"
            )
        if have["far"] < need["far"] and len(free):
            take = free[: need["far"] - have["far"]]
            add("far", take, ctx.dist.min_distance(take))
        if have["col"] >= need["col"] and have["near"] >= need["near"]:
            continue
        if len(col) == 0 or len(free) == 0:
            continue
        # Bisection between collided and free partners → configurations on the boundary.
        hi = col
        lo = free[rng.integers(0, len(free), size=len(col))]
        for _ in range(cfg.bisection_steps):
            mid = 0.5 * (lo + hi)
            cm = ctx.label.collided(mid)
            hi = np.where(cm[:, None], mid, hi)
            lo = np.where(cm[:, None], lo, mid)
        # Perturbations around the boundary points.
        k = cfg.perturbations_per_boundary
        base = np.repeat(lo, k, axis=0)
        sig = sigmas[rng.integers(0, len(sigmas), size=len(base))]
        qp = np.clip(
            base + rng.standard_normal(base.shape) * sig[:, None], robot.lower, robot.upper
        )
        cp = ctx.label.collided(qp)
        if have["col"] < need["col"]:
            qc = qp[cp][: need["col"] - have["col"]]
            add("col", qc, ctx.dist.min_distance(qc) if len(qc) else np.empty(0))
        if have["near"] < need["near"]:
            qf = qp[~cp]
            df = ctx.dist.min_distance(qf) if len(qf) else np.empty(0)
            inband = (df >= lo_b) & (df <= hi_b)
            add("near", qf[inband], df[inband])
    else:  # pragma: no cover - only with absurd settings
        raise ConfigError(
            f"--strategy boundary could not fill its quotas ({have} of {need} rows) for "
            f"{robot.name}: the near band {cfg.near_band_m} m or the collided fraction "
            f"{cfg.collided_fraction} is out of reach; widen the band or use --strategy uniform"
        )
    q = np.concatenate([np.concatenate(buckets[k]) for k in ("col", "near", "far") if need[k]])
    d = np.concatenate([np.concatenate(dists[k]) for k in ("col", "near", "far") if need[k]])
    c = np.concatenate([np.full(need[k], k == "col") for k in ("col", "near", "far") if need[k]])
    perm = rng.permutation(len(q))
    return {"q": q[perm], "collided": c[perm], "min_distance": d[perm]}


def sample_self_collision(
    robot: RobotModel,
    config: SelfCollisionSamplerConfig,
    out: str | Path,
    *,
    workers: int = 1,
    on_shard: Callable[[int, int], None] | None = None,
    backend: str = "local",
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Generate (or resume) a self-collision dataset in ``out``; return the summary.

    ``on_shard(rows_done_total, rows_total)`` is called after each shard is written.
    ``backend`` (``"local"`` process pool or ``"ray"``, with ``ray_address``) decides where the
    shards are computed (:func:`~boundary_learn.sampling.backends.map_shards`), never what they
    hold: the dataset is the same bytes either way, and either backend resumes the other's.
    """
    config.validate()
    check_backend(backend, ray_address)  # before the directory is made
    writer = DatasetWriter(
        Path(out),
        kind="self_collision",
        robot=robot.identity(),
        config={
            "sampler": config.to_dict(),
            "allowed_pairs": [list(p) for p in robot.allowed_pairs],
        },
        fields=fields_for(robot),
        n_shards=config.n_shards,
    )
    pending = writer.pending()
    done_rows = sum(s["rows"] for s in writer.manifest["shards"])
    if on_shard:
        on_shard(done_rows, config.n)
    t0 = time.perf_counter()
    new_rows = 0
    for index, cols in map_shards(
        generate_shard,
        pending,
        init=_init_context,
        init_args=(robot.spec, config, robot.identity()),
        workers=workers,
        backend=backend,
        address=ray_address,
    ):
        writer.write_shard(index, cols)
        new_rows += len(cols["q"])
        done_rows += len(cols["q"])
        if on_shard:
            on_shard(done_rows, config.n)
    elapsed = time.perf_counter() - t0
    from boundary_learn.dataset.store import load_dataset

    ds = load_dataset(out, allow_incomplete=True, verify=False)
    counts = summarize(ds.collided, ds.min_distance)
    manifest = writer.finish(counts)
    return {
        **counts,
        "out": str(out),
        "new_rows": new_rows,
        "resumed_rows": config.n - new_rows,
        "seconds": elapsed,
        "configs_per_second": new_rows / elapsed if elapsed > 0 and new_rows else None,
        "shards": len(manifest["shards"]),
        "backend": backend,
    }

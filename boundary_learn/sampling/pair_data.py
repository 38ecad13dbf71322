"""Per-pair signed-distance data for the pairwise SCA form (exact geometry, python-fcl).

A pair's distance depends only on the joints of the chain between its two links, so each pair
gets its own near-contact rows: from uniform configurations where the pair is within
``seed_band_m`` of contact, only that pair's chain joints are perturbed (Gaussian, several
scales) and only that pair is labelled. Together with the uniform rows (every pair labelled)
this puts most of every head's data where its distance is small, at about one GJK call per row.

Arrays (all float64, metres / radians):

* ``uniform_q`` (N, n), ``uniform_d`` (N, P): every pair's signed distance (convex hulls, mesh
  distance where hulls touch but meshes do not: :class:`~boundary_learn.sampling.labeler.
  SelfCollisionLabeler`);
* ``focused_q`` (M, n), ``focused_d`` (M,), ``focused_pair`` (M,) int: one pair per row.

Files are plain ``.npz`` (no pickle) with a JSON manifest (robot identity, pairs, seed, counts).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn._version import __version__
from boundary_learn.errors import ConfigError

__all__ = ["PairData", "generate_pair_data", "label_pairs"]

_SIGMAS = (0.03, 0.08, 0.2)


@dataclass
class PairData:
    """Per-pair training rows (see module docstring)."""

    pairs: list[tuple[str, str]]
    uniform_q: np.ndarray
    uniform_d: np.ndarray
    focused_q: np.ndarray
    focused_d: np.ndarray
    focused_pair: np.ndarray
    manifest: dict[str, Any]

    def rows(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        """(q (R, n), d (R,)) — every row that labels pair ``p``."""
        sel = self.focused_pair == p
        return (np.concatenate([self.uniform_q, self.focused_q[sel]]),
                np.concatenate([self.uniform_d[:, p], self.focused_d[sel]]))

    def array_digests(self) -> dict[str, str]:
        """sha256 of every array (what a dataset card records to check a regeneration)."""
        import hashlib

        return {k: hashlib.sha256(np.ascontiguousarray(getattr(self, k)).tobytes()).hexdigest()
                for k in ("uniform_q", "uniform_d", "focused_q", "focused_d", "focused_pair")}

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.npz, no pickle) atomically, with the arrays' sha256 in the
        manifest."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        self.manifest["array_sha256"] = self.array_digests()
        blob = np.frombuffer(json.dumps(self.manifest).encode(), dtype=np.uint8)
        tmp = p.with_name(p.name + ".tmp.npz")
        np.savez(tmp, manifest=blob, uniform_q=self.uniform_q, uniform_d=self.uniform_d,
                 focused_q=self.focused_q, focused_d=self.focused_d,
                 focused_pair=self.focused_pair)
        tmp.replace(p)
        return p

    @classmethod
    def load(cls, path: str | Path) -> PairData:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"pair data {p} not found; generate it with "
                              "`boundary-learn sample pairs`")
        with np.load(p, allow_pickle=False) as z:
            man = json.loads(bytes(z["manifest"]).decode())
            return cls([(str(a), str(b)) for a, b in man["pairs"]], z["uniform_q"],
                       z["uniform_d"], z["focused_q"], z["focused_d"], z["focused_pair"], man)


# ---------------------------------------------------------------------- labelling (workers)
@dataclass
class _Ctx:
    labeler: Any
    jobs: list[tuple[np.ndarray, int]]  # (q rows, pair index or -1 for all pairs)


def _init(spec: Any, disabled: dict[Any, Any], pairs: list[tuple[str, str]],
          jobs: list[tuple[np.ndarray, int]]) -> _Ctx:
    from boundary_learn.robot.model import RobotModel
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    robot = RobotModel(spec)
    robot.disabled_pairs = dict(disabled)
    return _Ctx(SelfCollisionLabeler(robot, "convex", pairs=pairs), jobs)


def _job(ctx: _Ctx, index: int) -> np.ndarray:
    q, p = ctx.jobs[index]
    return label_pairs(ctx.labeler, q, None if p < 0 else p)


def label_pairs(labeler: Any, q: np.ndarray, pair: int | None = None) -> np.ndarray:
    """Signed distances (m): (B, P) for every pair, or (B,) of pair index ``pair`` only."""
    if pair is None:
        return np.asarray(labeler.pair_distances(q))
    a, b = int(labeler.ia[pair]), int(labeler.ib[pair])
    poses = labeler.poses(q)
    out = np.empty(len(q))
    for k in range(len(q)):
        labeler._pose(a, poses[k, a])
        labeler._pose(b, poses[k, b])
        out[k] = labeler._distance_pair(a, b)
    return out


def _run(robot: Any, pairs: list[tuple[str, str]], jobs: list[tuple[np.ndarray, int]],
         workers: int) -> list[np.ndarray]:
    from boundary_learn.sampling.backends import map_shards

    res: dict[int, np.ndarray] = {}
    for i, r in map_shards(_job, list(range(len(jobs))), init=_init,
                           init_args=(robot.spec, dict(robot.disabled_pairs), pairs, jobs),
                           workers=workers):
        res[i] = r
    return [res[i] for i in range(len(jobs))]


def generate_pair_data(
    robot: Any,
    *,
    pairs: list[tuple[str, str]] | None = None,
    n_uniform: int = 200_000,
    n_focused: int = 20_000,
    seed_band_m: float = 0.08,
    seed: int = 0,
    workers: int = 1,
    chunk: int = 2000,
) -> PairData:
    """Uniform + per-pair focused rows (see module docstring) for ``robot``'s checked pairs."""
    from boundary_learn.export.pair_kinematics import PairKinematics

    t0 = time.perf_counter()
    pairs = list(robot.allowed_pairs if pairs is None else pairs)
    if not pairs:
        raise ConfigError(f"{robot.name} has no checked link pairs to learn")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 31]))
    lo, hi = robot.lower, robot.upper
    uq = robot.sample_uniform(rng, n_uniform)
    jobs = [(uq[s:s + chunk], -1) for s in range(0, n_uniform, chunk)]
    ud = np.concatenate(_run(robot, pairs, jobs, workers))
    tree = robot.tree
    kin = PairKinematics(tree, [(tree.link_index(a), tree.link_index(b)) for a, b in pairs],
                         robot.n_joints)
    fq, fp = [], []
    for p in range(len(pairs)):
        near = np.flatnonzero(ud[:, p] < seed_band_m)
        if near.size == 0:
            near = np.argsort(ud[:, p])[:max(1, n_uniform // 100)]
        base = uq[rng.choice(near, n_focused)]
        chain = kin.chain_q[p]
        sig = rng.choice(_SIGMAS, n_focused)[:, None]
        step = np.zeros_like(base)
        step[:, chain] = rng.normal(size=(n_focused, len(chain))) * sig
        fq.append(np.clip(base + step, lo, hi))
        fp.append(np.full(n_focused, p, dtype=np.int64))
    focused_q = np.concatenate(fq) if fq else np.zeros((0, robot.n_joints))
    focused_pair = np.concatenate(fp) if fp else np.zeros(0, dtype=np.int64)
    jobs = []
    for p in range(len(pairs)):
        rows = np.flatnonzero(focused_pair == p)
        jobs += [(focused_q[rows[s:s + chunk]], p) for s in range(0, len(rows), chunk)]
    focused_d = np.concatenate(_run(robot, pairs, jobs, workers)) if jobs else np.zeros(0)
    manifest = {
        "kind": "pair_distances",
        "robot": robot.identity(),
        "pairs": [list(p) for p in pairs],
        "n_uniform": int(n_uniform),
        "n_focused_per_pair": int(n_focused),
        "seed_band_m": float(seed_band_m),
        "perturbation_sigmas_rad": list(_SIGMAS),
        "seed": int(seed),
        "labels": "signed distance per pair, m (convex hulls; mesh distance where hulls touch)",
        "seconds": time.perf_counter() - t0,
        "toolkit_version": __version__,
    }
    return PairData(pairs, uq, ud, focused_q, focused_d, focused_pair, manifest)

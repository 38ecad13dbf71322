"""Pair intake: which link pairs of an arm are checked, measured on the arm (MoveIt style:
pairs always or never in contact over random configurations, by the exact labeler), and the
cache that makes every stage given the same URDF without an SRDF check the same pairs.

Above :mod:`boundary_learn.robot` (a pure description) and :mod:`boundary_learn.sampling`
(the labeler it measures with); :meth:`~boundary_learn.robot.profile.RobotProfile.robot`
calls :func:`computed_pairs_srdf` for a profile without an SRDF.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from boundary_learn.errors import ConfigError
from boundary_learn.robot.model import RobotModel, RobotSpec, adjacent_pairs
from boundary_learn.robot.pairs import default_configuration
from boundary_learn.robot.srdf import DisabledPair

__all__ = ["PairReport", "always_colliding_pairs", "compute_disabled_pairs",
           "computed_pairs_srdf", "disable_always_colliding", "pairs_cache_dir"]


@dataclass(frozen=True)
class PairReport:
    """Result of :func:`compute_disabled_pairs`.

    Attributes:
        disabled: pairs to exclude, with reasons.
        contact_fraction: pair → fraction of random samples in contact.
        n_samples: number of random configurations used.
    """

    disabled: list[DisabledPair]
    contact_fraction: dict[tuple[str, str], float]
    n_samples: int

    def reasons(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for d in self.disabled:
            out[d.reason] = out.get(d.reason, 0) + 1
        return out


def compute_disabled_pairs(
    robot: RobotModel,
    *,
    n_samples: int = 10_000,
    always_fraction: float = 0.95,
    seed: int = 0,
    geometry: str = "mesh",
) -> PairReport:
    """Disabled pairs of ``robot`` computed from its geometry (ignores any SRDF it has)."""
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    if n_samples < 1:
        raise ConfigError(f"--samples must be >= 1, got {n_samples}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    pairs = robot.all_pairs
    lab = SelfCollisionLabeler(robot, geometry, pairs=pairs)  # type: ignore[arg-type]
    disabled: dict[tuple[str, str], str] = {}
    for p in sorted(adjacent_pairs(robot)):
        disabled[p] = "Adjacent"
    default_hit = lab.collided_pairs(default_configuration(robot)[None])[0]
    for p, hit in zip(pairs, default_hit, strict=True):
        if hit and p not in disabled:
            disabled[p] = "Default"
    rng = np.random.default_rng(seed)
    counts = np.zeros(len(pairs))
    for start in range(0, n_samples, 2000):
        q = robot.sample_uniform(rng, min(2000, n_samples - start))
        counts += lab.collided_pairs(q).sum(axis=0)
    frac = counts / n_samples
    for p, f in zip(pairs, frac, strict=True):
        if p in disabled:
            continue
        if f > always_fraction:
            disabled[p] = "Always"
        elif f == 0.0:
            disabled[p] = "Never"
    return PairReport(
        disabled=[DisabledPair(a, b, r) for (a, b), r in sorted(disabled.items())],
        contact_fraction={p: float(f) for p, f in zip(pairs, frac, strict=True)},
        n_samples=n_samples,
    )


def always_colliding_pairs(
    robot: RobotModel,
    *,
    n_samples: int = 200,
    fraction: float = 0.95,
    seed: int = 0,
) -> dict[tuple[str, str], float]:
    """Allowed pairs in contact in more than ``fraction`` of ``n_samples`` uniform configurations.

    A sanity check of a robot's allowed pairs (cheap: a few hundred configurations): such a pair
    makes (nearly) every configuration "collided" — typically links joined by a fixed joint that
    the SRDF forgot. Returns pair → contact fraction (empty when all is well).
    """
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    pairs = robot.allowed_pairs
    if not pairs or n_samples < 1:
        return {}
    lab = SelfCollisionLabeler(robot, "mesh", pairs=pairs)
    q = robot.sample_uniform(np.random.default_rng(seed), n_samples)
    frac = lab.collided_pairs(q).mean(axis=0)
    return {p: float(f) for p, f in zip(pairs, frac, strict=True) if f > fraction}


def disable_always_colliding(
    robot: RobotModel, found: dict[tuple[str, str], float]
) -> RobotModel:
    """``robot`` rebuilt with the ``found`` pairs disabled (reason ``Always``), spec included —
    so worker processes that rebuild the model from its spec agree."""
    extra = tuple(robot.spec.extra_disabled) + tuple(
        (a, b, "Always") for (a, b) in sorted(found)
    )
    return RobotModel(replace(robot.spec, extra_disabled=extra))


#: Bumped when :func:`compute_disabled_pairs`'s defaults or rules change (part of the cache key
#: of :func:`computed_pairs_srdf`).
_PAIRS_CACHE_VERSION = "1"


def pairs_cache_dir() -> Path:
    """Folder of the computed pair sets: ``$XDG_CACHE_HOME/boundary_learn/pairs`` (default
    ``~/.cache/boundary_learn/pairs``)."""
    import os

    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "boundary_learn" / "pairs"


def computed_pairs_srdf(spec: RobotSpec, cache_dir: str | Path | None = None) -> Path:
    """The SRDF of the pairs :func:`compute_disabled_pairs` computes (defaults: 10 000 samples,
    seed 0) for the robot ``spec`` describes (its own SRDF, if any, ignored), cached.

    Every stage given the same URDF without an SRDF (``--urdf X`` alone, or a profile that names
    none) must check the same link pairs — a dataset, the model trained on it and the simulation
    that loads the model all record and compare the pair set. The computation is deterministic,
    and its result is written once to ``cache_dir/<key>.srdf`` (atomically), ``key`` = SHA-256
    of the URDF's and every collision mesh's content, the locked joints, the robot name and the
    rules' version; later calls (any stage, any process) read that file.
    """
    import dataclasses
    import hashlib
    import json

    from boundary_learn.robot.assets import sha256_file
    from boundary_learn.robot.srdf import write_srdf

    base = dataclasses.replace(spec, srdf=None)
    robot = RobotModel(base)
    meshes = sorted({sha256_file(src) for g in robot.geometry.values() for src in g.sources
                     if Path(src).is_file()})
    key = hashlib.sha256(json.dumps({
        "urdf": robot.urdf_sha256, "meshes": meshes, "name": robot.name,
        "locked": sorted((k, float(v)) for k, v in spec.locked_joints.items()),
        "version": _PAIRS_CACHE_VERSION,
    }, sort_keys=True).encode()).hexdigest()
    folder = Path(cache_dir) if cache_dir is not None else pairs_cache_dir()
    path = folder / f"{key[:32]}.srdf"
    if path.is_file():
        return path
    rep = compute_disabled_pairs(robot)
    try:
        write_srdf(path, robot.name, rep.disabled,
                   comment=f"boundary-learn: pairs computed from {robot.urdf_path.name} "
                   f"(MoveIt style, {rep.n_samples} samples, seed 0), cache key {key[:32]}")
    except OSError as e:
        raise ConfigError(
            f"cannot write the computed link pairs of {robot.name} to {folder} ({e.strerror}); "
            "set XDG_CACHE_HOME to a writable folder, or give the robot an SRDF (--srdf, or "
            "`boundary-learn robot pairs --urdf X --out X.srdf`)") from None
    return path

"""Active refinement of a learned self-collision boundary on its own level sets.

What a CBF relies on is where the level sets {Γ = 0} and {Γ = ε*} (ε* the certified margin) lie
in the true configuration space — not uniform accuracy. Errors there are rare under uniform or
boundary-focused sampling, so each round samples exactly there (the active-learning idea of
Fastron, Das & Yip 2017/2020, and DiffCo, Zhi et al. 2022: query labels where the model's
decision boundary is, exploit around it), adds Gaussian neighbours of those points on both sides
of the true boundary (Koptev et al. 2021: sample around boundary configurations), and optionally
configurations visited by closed-loop runs (``log.npz`` files with a ``q`` array). Round r:

1. **measure** model M_r with :func:`boundary_learn.certify.certify` (fresh seeds per round):
   the colliding fraction and true-distance percentiles of {Γ = 0}, the certified margin ε*_r
   (the smallest level whose sampled level set has no colliding point) and the statistics of
   its verification sample; uniform / near-boundary accuracy when test sets are given;
2. **sample** ``per_round`` configurations: on {Γ = 0}, on {Γ = ε*_r / 2} and on {Γ = ε*_r}
   (:func:`boundary_learn.certify.sample_level_set`, seeds independent of the measurement),
   Gaussian neighbours of those points, and visited configurations;
3. **label** them exactly (:class:`boundary_learn.certify.ExactLabeler`: mesh-BVH collision
   and convex signed distance, the labels of every self-collision dataset);
4. **append** them as shard r of a new sharded, checksummed dataset (never the user's data);
5. **fine-tune** M_r from its exported numpy weights on the new rows (all rounds so far,
   repeated ``new_repeat`` times per epoch) mixed with ``replay_rows`` rows of the original data
   (against forgetting), → M_{r+1}.

After the last round M_K is measured the same way on fresh seeds. In ``<out>.refine/``,
``round-XX.json`` holds the measurement of the model entering round XX (and the round's
fine-tune record) and ``round-XX.npz`` the model round XX produced (M_{XX+1}); a re-run skips
finished rounds (and resumes an interrupted fine-tune from its checkpoint). The output model's
metadata (``refinement``) and ``<out>.refine.json`` record per round what it bought.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from boundary_learn._version import __version__
from boundary_learn.certify import ExactLabeler, sample_level_set
from boundary_learn.certify.certify import certify
from boundary_learn.dataset import DatasetWriter, check_robot, load_dataset, read_manifest
from boundary_learn.errors import (
    BoundaryLearnError,
    ConfigError,
    DatasetError,
    RobotMismatchError,
)
from boundary_learn.export.evaluators import SCAModel, load_model, mlp_to_arrays
from boundary_learn.export.modelfile import read_model_file, write_model_file
from boundary_learn.robot.model import RobotModel
from boundary_learn.sampling.self_collision import fields_for, summarize
from boundary_learn.training.loop import LoopConfig, LoopState, pick_device, train_loop
from boundary_learn.training.metrics import sca_classification_metrics
from boundary_learn.training.sca import (
    conservative_huber,
    evaluate_sca_net,
    logistic_loss,
    manifest_sha256,
    tanh_mlp_from_weights,
)


@dataclass
class RefineConfig:
    """Active-refinement settings (copied into the refinement dataset and the model file).

    Attributes:
        rounds: refinement rounds K (each: measure, sample, label, append, fine-tune).
        per_round: labelled configurations added per round (level-set points + neighbours +
            visited configurations).
        level_fractions: the sampled levels as fractions of ε*_r (default 0, ½, 1: {Γ = 0},
            {Γ = ε*/2}, {Γ = ε*}).
        level_shares: shares of the level-set points taken on those levels (normalised).
        neighbour_fraction: fraction of the level-set points that are Gaussian neighbours of
            other level-set points instead (Koptev-style; both sides of the true boundary).
        neighbour_sigma_rad: standard deviation of those perturbations, rad per joint.
        exploit_fraction: share of ``per_round`` spent on neighbours (σ/2) of the round's worst
            offenders — truly colliding points with Γ ≥ ε*/4 (Fastron's exploitation step);
            they are what sets ε*, and the level sets alone find them rarely.
        visited_fraction: share of ``per_round`` taken from the visited configurations (when
            given; each drawn one is jittered by ``neighbour_sigma_rad`` / 2).
        certify_n: level-set points per level of every per-round certification (Γ = 0
            statistics, ε* search, and its verification on fresh points).
        epochs_per_round: fine-tuning epochs per round (over replay + repeated new rows).
        minutes_per_round: wall-clock budget of one fine-tune (None = epochs only); resumable.
        lr: fine-tuning learning rate (cosine decay within the round).
        batch_size: rows per Adam step.
        replay_rows: rows of the original dataset mixed into every round (seeded subset).
        new_repeat: times each refinement row appears per epoch (its weight).
        overestimate_weight: distance form — weight of over-estimated distance in the
            conservative Huber loss (:func:`~boundary_learn.training.sca.conservative_huber`).
        distance_clip_m: distance form — the clip of the targets (m); default: the model's.
        val_fraction: share of each round's new rows held out (with the same share of replay
            rows) for the best-epoch choice.
        seed: master seed (sampling, replay subset, shuffling); fresh per round.
        device: torch device for fine-tuning.
    """

    rounds: int = 3
    per_round: int = 20_000
    level_fractions: tuple[float, ...] = (0.0, 0.5, 1.0)
    level_shares: tuple[float, ...] = (0.4, 0.2, 0.4)
    neighbour_fraction: float = 0.3
    neighbour_sigma_rad: float = 0.03
    exploit_fraction: float = 0.0
    visited_fraction: float = 0.2
    certify_n: int = 4000
    epochs_per_round: int = 3
    minutes_per_round: float | None = 4.0
    lr: float = 5e-4
    batch_size: int = 4096
    replay_rows: int = 400_000
    new_repeat: int = 4
    overestimate_weight: float = 1.0
    distance_clip_m: float | None = None
    val_fraction: float = 0.05
    seed: int = 0
    device: str = "cpu"

    def validate(self) -> None:
        if self.rounds <= 0:
            raise ConfigError(f"--rounds must be a positive number of rounds, got {self.rounds}")
        if self.per_round < 10:
            raise ConfigError(f"--per-round must be at least 10, got {self.per_round}")
        if len(self.level_shares) != len(self.level_fractions) or not self.level_shares or \
                min(self.level_shares) < 0 or sum(self.level_shares) <= 0:
            raise ConfigError("level shares must be non-negative, one per level fraction, "
                              "not all zero")
        if not 0 <= self.neighbour_fraction < 1 or not 0 <= self.visited_fraction < 1 or \
                not 0 <= self.exploit_fraction < 1:
            raise ConfigError("neighbour, visited and exploit fractions must be in [0, 1)")
        if self.neighbour_sigma_rad <= 0:
            raise ConfigError("neighbour sigma must be positive")
        if self.certify_n < 10:
            raise ConfigError("certify_n must be at least 10")
        if self.epochs_per_round < 1 or not 0 < self.lr < math.inf or self.batch_size < 1 or \
                self.new_repeat < 1 or self.replay_rows < 0:
            raise ConfigError("epochs, learning rate (finite), batch size, repeat must be "
                              "positive, replay rows >= 0")
        if self.minutes_per_round is not None and not 0 < self.minutes_per_round < math.inf:
            raise ConfigError(f"--minutes-per-round must be a finite number > 0, got "
                              f"{self.minutes_per_round}")
        if not math.isfinite(self.overestimate_weight):
            raise ConfigError("--overestimate-weight must be a finite number >= 1")
        if not self.overestimate_weight >= 1.0:
            raise ConfigError("over-estimate weight must be >= 1")
        if not 0 < self.val_fraction < 0.5:
            raise ConfigError("validation fraction must be in (0, 0.5)")
        if self.seed < 0:
            raise ConfigError(f"--seed must be a non-negative integer, got {self.seed}")
        if self.device not in ("cpu", "cuda", "auto"):
            raise ConfigError(f"--device must be cpu, cuda or auto, got {self.device!r}")
        if self.device == "cuda" and not torch.cuda.is_available():
            raise ConfigError("--device cuda: no CUDA device is available (use cpu)")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["level_shares"] = list(self.level_shares)
        d["level_fractions"] = list(self.level_fractions)
        if d["level_fractions"] == [0.0, 0.5, 1.0]:  # configs of earlier runs stay valid
            del d["level_fractions"]
        if d["exploit_fraction"] == 0.0:
            del d["exploit_fraction"]
        return d


# ---------------------------------------------------------------------------- measurement
def _sample_levels(model: Any, levels: list[float], counts: list[int], seed: int
                   ) -> list[np.ndarray]:
    out = []
    for i, (lev, k) in enumerate(zip(levels, counts, strict=True)):
        if k <= 0:
            out.append(np.empty((0, model.n_joints)))
            continue
        s = sample_level_set(model, model.lower, model.upper, lev, k,
                             np.random.SeedSequence([seed, 7, i]))
        out.append(np.asarray(s.q))
    return out


def _test_metrics(model: SCAModel, uniform_test: Path | None, near_test: Path | None
                  ) -> dict[str, Any]:
    if uniform_test is None or near_test is None:
        return {}
    return evaluate_sca_net(model, uniform_test, near_test)


def _summ_test(rep: dict[str, Any]) -> dict[str, Any]:
    if not rep:
        return {}
    return {"uniform_accuracy": rep["uniform"]["accuracy"],
            "uniform_fnr": rep["uniform"]["fnr"],
            "near_boundary_accuracy": rep["near_boundary"]["accuracy"],
            "near_boundary_fnr": rep["near_boundary"]["fnr"],
            "zero_fnr_margin": rep["zero_fnr_margin"]}


# ---------------------------------------------------------------------------- main
def _visited_configs(paths: list[Path], robot: RobotModel) -> np.ndarray:
    qs = []
    for p in paths:
        if not Path(p).is_file():
            raise ConfigError(f"visited log not found: {p}")
        try:
            z = np.load(p, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise ValueError("a single .npy array, not an .npz archive")
            with z:
                if "q" not in z.files:
                    raise ConfigError(f"{p} has no 'q' array (a closed-loop log.npz has one)")
                q = np.asarray(z["q"], dtype=np.float64)
        except ConfigError:
            raise
        except Exception as e:  # BadZipFile (truncated), EOFError, CRC errors, ValueError, ...
            raise ConfigError(f"--visited {p} is not a readable .npz log ({type(e).__name__}: "
                              f"{str(e)[:120] or 'truncated?'}); give an intact log.npz of a "
                              "simulate or campaign run") from None
        if q.ndim != 2 or q.shape[1] != robot.n_joints or not np.isfinite(q).all():
            raise ConfigError(f"{p}: 'q' must be a finite (T, {robot.n_joints}) array")
        qs.append(q)
    return np.concatenate(qs) if qs else np.empty((0, robot.n_joints))


def _round_paths(out: Path) -> tuple[Path, Path]:
    work = out.with_name(out.stem + ".refine")
    data = out.with_name(out.stem + ".refine-data")
    return work, data


def refine(
    model: str | Path,
    data: str | Path,
    out: str | Path,
    cfg: RefineConfig,
    *,
    robot: RobotModel | None = None,
    visited: list[Path] | None = None,
    uniform_test: str | Path | None = None,
    near_test: str | Path | None = None,
    data_out: str | Path | None = None,
    force: bool = False,
    progress: Any = None,
) -> dict[str, Any]:
    """Refine the SCA model file ``model`` for ``cfg.rounds`` rounds; write ``out`` (.npz).

    Args:
        model: exported SCA model (classification or distance form).
        data: the model's training dataset (read only; replay rows against forgetting).
        out: refined model file to write; ``<out>.refine.json`` gets the per-round record.
        cfg: settings (:class:`RefineConfig`).
        robot: the robot (default: the bundled preset named in the model file); must match.
        visited: closed-loop ``log.npz`` files whose ``q`` arrays are sampled each round.
        uniform_test, near_test: independent test datasets for uniform / near-boundary accuracy.
        data_out: refinement dataset directory (default ``<out stem>.refine-data`` next to out).
        force: overwrite an existing ``out`` (finished rounds are still reused).
        progress: optional callable(str) for one-line progress messages.

    Returns:
        dict with ``out``, ``rounds`` (per-round records) and ``dataset``.
    """
    cfg.validate()
    say = progress or (lambda _msg: None)
    model, data, out = Path(model), Path(data), Path(out)
    if out.resolve() == model.resolve():
        raise ConfigError("--out must differ from --model (the input model is never modified)")
    if out.exists() and not force:
        raise ConfigError(f"{out} exists; pass --force to overwrite it")
    m0, robot = _refine_inputs(model, data, robot, uniform_test, near_test)
    vis = _visited_configs(list(visited or []), robot)
    work, ddir = _round_paths(out)
    ddir = Path(data_out) if data_out is not None else ddir
    if ddir.resolve() == data.resolve():
        raise ConfigError("the refinement dataset must be a new directory, not --data")
    form = m0.form
    clip = cfg.distance_clip_m or float(
        m0.meta.get("training", {}).get("config", {}).get("distance_clip_m", 0.10))
    if form != "distance" and cfg.overestimate_weight != 1.0:
        raise ConfigError("--overestimate-weight applies to distance-form models only")
    base_sha = arrays_digest(read_model_file(model)[0])
    work.mkdir(parents=True, exist_ok=True)
    writer = DatasetWriter(
        ddir, kind="self_collision", robot=robot.identity(),
        config={"generator": "refine", "base_model": model.name,
                "base_model_arrays_sha256": base_sha,
                "base_data_manifest_sha256": manifest_sha256(data),
                "visited_rows": len(vis),
                "refine": cfg.to_dict(),
                "allowed_pairs": [list(p) for p in robot.allowed_pairs]},
        fields=fields_for(robot), n_shards=cfg.rounds,
    )
    labels = ExactLabeler(robot)
    uniform_test = Path(uniform_test) if uniform_test is not None else None
    near_test = Path(near_test) if near_test is not None else None
    records: list[dict[str, Any]] = []
    current: SCAModel = m0
    current_path = model
    replay: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    for r in range(cfg.rounds + 1):
        rpath = work / f"round-{r:02d}.npz"
        # --- measure M_r (cached in the round's model file / record)
        rec_path = work / f"round-{r:02d}.json"
        if rec_path.is_file() and (r == 0 or rpath.is_file()):
            rec = json.loads(rec_path.read_text())
        else:
            say(f"round {r}: measuring {current_path.name}")
            rec = _measure(current, robot, labels, cfg, r, uniform_test, near_test)
            rec["model"] = str(current_path)
            rec_path.write_text(json.dumps(rec, indent=1))
        if r == cfg.rounds:
            records.append(rec)
            break
        eps = float(rec["margin"])
        # --- sample + label + append shard r
        if r not in writer.done_indices:
            say(f"round {r}: sampling {cfg.per_round} configurations (ε* = {eps:.4g})")
            writer.write_shard(r, _round_rows(current, eps, vis, cfg, r, robot, labels))
        ds_new = load_dataset(ddir, allow_incomplete=True)
        shard_rows = np.cumsum([0] + [int(s["rows"]) for s in ds_new.manifest["shards"]])
        c_r = np.asarray(ds_new.collided)[shard_rows[r] : shard_rows[r + 1]]
        d_r = np.asarray(ds_new.min_distance)[shard_rows[r] : shard_rows[r + 1]]
        rec["round_rows"] = summarize(c_r, d_r)
        # --- fine-tune → M_{r+1}
        if not _model_ok(rpath):
            if replay is None:
                replay = _replay_rows(data, cfg)
            say(f"round {r}: fine-tuning on {len(ds_new)} refinement rows + "
                f"{len(replay[0])} replay rows")
            ft = _fine_tune(current, form, clip, (np.asarray(ds_new.q),
                            np.asarray(ds_new.collided), np.asarray(ds_new.min_distance)),
                            replay, cfg, r, rpath, ddir, data, progress=say)
            rec["fine_tune"] = ft
        else:
            rec["fine_tune"] = read_model_file(rpath)[0].get("refinement_round", {})
        rec_path.write_text(json.dumps(rec, indent=1))
        records.append(rec)
        current = load_model(rpath, robot=robot)
        current_path = rpath
    return _finish(model, out, ddir, writer, records, current_path, base_sha, cfg, visited)


def _round_rows(current: SCAModel, eps: float, vis: np.ndarray, cfg: RefineConfig, r: int,
                robot: RobotModel, labels: ExactLabeler) -> dict[str, np.ndarray]:
    """Round ``r``'s new rows, exactly labelled: configurations near the current model's
    certified level set (and the visited ones), plus the exploitation share around its errors."""
    n_x = round(cfg.per_round * cfg.exploit_fraction)
    q_new = _round_configs(current, eps, vis, cfg, r, robot, cfg.per_round - n_x)
    lab = labels(q_new)
    col, dist = lab.collided, lab.distance
    if n_x:
        q_x = _exploit(current, eps, q_new, col, n_x, cfg, r, robot)
        lab_x = labels(q_x)
        q_new = np.concatenate([q_new, q_x])
        col = np.concatenate([col, lab_x.collided])
        dist = np.concatenate([dist, lab_x.distance])
    return {"q": q_new, "collided": col, "min_distance": dist}


def _refine_inputs(model: Path, data: Path, robot: RobotModel | None,
                   uniform_test: str | Path | None, near_test: str | Path | None
                   ) -> tuple[SCAModel, RobotModel]:
    """The model to refine and its robot (default: the bundled preset it names), every input
    checked against them before the first round: an SCA model, a self-collision dataset and
    test datasets of the same robot."""
    m0 = load_model(model)
    if not isinstance(m0, SCAModel):
        raise ConfigError(f"{model} is a {m0.kind} model; refine needs an SCA model")
    if robot is None:
        try:
            robot = RobotModel.from_preset(m0.robot_name)
        except Exception:
            raise RobotMismatchError(
                f"model {model} is for robot {m0.robot_name!r}, which is not bundled; pass the "
                "robot (`refine --profile FILE` or `--urdf PATH [--srdf PATH]`; Python: "
                "refine(..., robot=RobotProfile.load(FILE).robot()))"
            ) from None
    m0.check_robot(robot)
    man = read_manifest(data)
    if man.get("kind") != "self_collision":
        raise ConfigError(f"{data} is a {man.get('kind')} dataset; refine needs self_collision")
    check_robot(man["robot"], robot.identity(), what=f"dataset {data}")
    for opt, tp in (("--uniform-test", uniform_test), ("--near-test", near_test)):
        if tp is not None:  # checked before the first round, not after it
            try:
                tm = read_manifest(tp)
            except BoundaryLearnError as e:
                raise ConfigError(f"{opt}: {e}") from None
            if tm.get("kind") != "self_collision":
                raise ConfigError(f"{opt} {tp} is a {tm.get('kind')} dataset; it must be "
                                  "self_collision")
            check_robot(tm["robot"], robot.identity(), what=f"{opt} dataset {tp}")
    return m0, robot


def _finish(model: Path, out: Path, ddir: Path, writer: DatasetWriter,
            records: list[dict[str, Any]], current_path: Path, base_sha: str,
            cfg: RefineConfig, visited: Any) -> dict[str, Any]:
    """Close the refinement dataset, write the refined model (the last round's, with the
    refinement record) and ``<out>.refine.json``; return the summary."""
    ds_final = load_dataset(ddir, allow_incomplete=True, verify=False)
    if not read_manifest(ddir).get("complete"):
        writer.finish(summarize(np.asarray(ds_final.collided), np.asarray(ds_final.min_distance)))
    final = records[-1]
    meta, arrays = read_model_file(current_path)
    meta["refinement"] = {
        "base_model": str(model), "base_model_arrays_sha256": base_sha,
        "config": cfg.to_dict(), "dataset": str(ddir),
        "dataset_manifest_sha256": manifest_sha256(ddir),
        "rounds": [_short(x) for x in records],
        "visited_logs": [str(v) for v in (visited or [])],
    }
    if final.get("test_full"):
        meta["metrics"] = final["test_full"]
    meta.pop("refinement_round", None)
    write_model_file(out, arrays, meta)
    summary = {"out": str(out), "dataset": str(ddir), "rounds": [_short(x) for x in records]}
    out.with_name(out.stem + ".refine.json").write_text(json.dumps(summary, indent=1))
    return summary


def arrays_digest(meta: dict[str, Any]) -> str:
    """Identity of a model file's numbers (sha256 over its per-array digests). Unlike the
    metadata digest it survives ``certify --write``, so a resumed refinement still matches."""
    return hashlib.sha256(json.dumps(meta.get("array_sha256", {}), sort_keys=True).encode()
                          ).hexdigest()


def _model_ok(path: Path) -> bool:
    try:
        read_model_file(path)
    except Exception:
        return False
    return True


def _short(rec: dict[str, Any]) -> dict[str, Any]:
    """The per-round record without the bulky full test report."""
    return {k: v for k, v in rec.items() if k != "test_full"}


def _measure(model: SCAModel, robot: RobotModel, labels: ExactLabeler, cfg: RefineConfig,
             r: int, uniform_test: Path | None, near_test: Path | None) -> dict[str, Any]:
    """Certify M_r (:func:`boundary_learn.certify.certify`, ``certify_n`` points per level,
    fresh seeds per round): Γ = 0 statistics, ε* and the statistics of its verification sample;
    plus accuracy on the independent test datasets when given."""
    t0 = time.perf_counter()
    cert = certify(model, labels, n=cfg.certify_n, seed=cfg.seed * 1000 + 500 + r,
                   other_levels=[], n_uniform=0, n_near=0)
    t1 = time.perf_counter()
    margin = cert.margin
    if margin is None:  # no clean level found within the search: fall back, say so
        margin = float(model.metrics.get("zero_fnr_margin", 0.0))
    rep = _test_metrics(model, uniform_test, near_test)
    ls = {"zero": _stats(cert.level_set.to_dict())}
    if cert.margin_stats is not None:
        ls["margin"] = _stats(cert.margin_stats.to_dict())
    else:
        ls["margin"] = {"n": 0, "colliding": 0, "colliding_ub95": 1.0,
                        "distance_percentiles_m": {}, "note": "ε* search failed"}
    return {"round": r, "margin": float(margin), "margin_certified": cert.margin is not None,
            "level_sets": ls, "test": _summ_test(rep), "test_full": rep,
            "search_trials": len(cert.search),
            "seconds": {"certify": t1 - t0, "measure_total": time.perf_counter() - t0}}


def _stats(d: dict[str, Any]) -> dict[str, Any]:
    keep = ("level", "n", "colliding", "colliding_fraction", "colliding_ub95",
            "distance_percentiles_m", "distance_min_m")
    return {k: d[k] for k in keep if k in d}


def _exploit(model: SCAModel, eps: float, q: np.ndarray, collided: np.ndarray, n: int,
             cfg: RefineConfig, r: int, robot: RobotModel) -> np.ndarray:
    """``n`` Gaussian neighbours (σ = ``neighbour_sigma_rad`` / 2) of the worst offenders among
    the labelled round points: truly colliding configurations the model calls free with
    Γ ≥ ε*/4 (at least the 50 colliding points of largest Γ) — Fastron's exploitation step."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 37, r]))
    g = np.asarray(model.value(q)) if len(q) else np.empty(0)
    idx = np.flatnonzero(collided & (g >= 0.25 * eps))
    if len(idx) < 50:
        col = np.flatnonzero(collided)
        idx = col[np.argsort(-g[col])][:50]
    if len(idx) == 0:
        idx = np.argsort(g)[:50]  # no colliding point at all: the lowest-Γ ones
    base = q[idx[rng.integers(0, len(idx), size=n)]]
    return np.clip(base + rng.standard_normal(base.shape) * 0.5 * cfg.neighbour_sigma_rad,
                   robot.lower, robot.upper)


def _round_configs(model: SCAModel, eps: float, vis: np.ndarray, cfg: RefineConfig, r: int,
                   robot: RobotModel, n_total: int) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 31, r]))
    n_vis = round(n_total * cfg.visited_fraction) if len(vis) else 0
    n_ls = n_total - n_vis
    n_nb = round(n_ls * cfg.neighbour_fraction)
    n_on = n_ls - n_nb
    sh = np.asarray(cfg.level_shares, dtype=np.float64)
    sh = sh / sh.sum()
    counts = np.floor(sh * n_on).astype(int)
    counts[0] += n_on - counts.sum()
    levels = [f * eps for f in cfg.level_fractions]
    parts = _sample_levels(model, levels, [int(c) for c in counts],
                           seed=cfg.seed * 1000 + 100 + r)
    on = np.concatenate(parts)
    out = [on]
    if n_nb and len(on):
        base = on[rng.integers(0, len(on), size=n_nb)]
        out.append(np.clip(base + rng.standard_normal(base.shape) * cfg.neighbour_sigma_rad,
                           robot.lower, robot.upper))
    if n_vis:
        base = vis[rng.integers(0, len(vis), size=n_vis)]
        out.append(np.clip(base + rng.standard_normal(base.shape) * 0.5 *
                           cfg.neighbour_sigma_rad, robot.lower, robot.upper))
    q = np.concatenate(out)
    return q[rng.permutation(len(q))]


def _replay_rows(data: Path, cfg: RefineConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ds = load_dataset(data)
    n = len(ds)
    k = min(cfg.replay_rows, n)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 17]))
    idx = np.sort(rng.choice(n, size=k, replace=False)) if k < n else np.arange(n)
    return (np.asarray(ds.q)[idx], np.asarray(ds.collided)[idx],
            np.asarray(ds.min_distance)[idx])


def _fine_tune(
    current: SCAModel, form: str, clip: float,
    new: tuple[np.ndarray, np.ndarray, np.ndarray],
    replay: tuple[np.ndarray, np.ndarray, np.ndarray],
    cfg: RefineConfig, r: int, out: Path, ddir: Path, data: Path, progress: Any,
) -> dict[str, Any]:
    q_new, c_new, d_new = new
    q_rep, c_rep, d_rep = replay
    if form == "distance" and not (np.isfinite(d_new).all() and np.isfinite(d_rep).all()):
        raise DatasetError(f"{data} has rows without distances; the distance form needs them")
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 53, r]))
    pn, pr = rng.permutation(len(q_new)), rng.permutation(len(q_rep))
    vn, vr = max(1, int(cfg.val_fraction * len(q_new))), int(cfg.val_fraction * len(q_rep))
    tn, tr = pn[vn:], pr[vr:]
    tr_idx = np.concatenate([np.tile(tn, cfg.new_repeat)])
    q_tr = np.concatenate([q_new[tr_idx], q_rep[tr]])
    c_tr = np.concatenate([c_new[tr_idx], c_rep[tr]])
    d_tr = np.concatenate([d_new[tr_idx], d_rep[tr]])
    q_va = np.concatenate([q_new[pn[:vn]], q_rep[pr[:vr]]])
    c_va = np.concatenate([c_new[pn[:vn]], c_rep[pr[:vr]]])
    dev = pick_device(cfg.device)
    torch.manual_seed(cfg.seed * 1000 + r)
    scale = clip if form == "distance" else 1.0
    periodic = tuple(int(j) for j in current.input_map.periodic) if current.input_map else ()
    net = tanh_mlp_from_weights(current.net, current.lower, current.upper, scale,
                                periodic).to(dev)
    qt = torch.tensor(q_tr, dtype=torch.float32, device=dev)
    qv = torch.tensor(q_va, dtype=torch.float32, device=dev)
    if form == "distance":
        tgt = torch.tensor(np.clip(d_tr, -clip, clip) / clip, dtype=torch.float32, device=dev)
        w_over = cfg.overestimate_weight

        def loss_fn(x: torch.Tensor, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
            return conservative_huber(net(x)[:, 0] / clip, batch[1], w_over)
    else:
        tgt = torch.tensor(c_tr, dtype=torch.float32, device=dev)

        def loss_fn(x: torch.Tensor, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
            return logistic_loss(net(x)[:, 0], batch[1])

    def val_metric(m: torch.nn.Module) -> dict[str, float]:
        g = torch.cat([m(qv[s : s + 65536])[:, 0] for s in range(0, len(qv), 65536)])
        res = sca_classification_metrics(g.cpu().numpy().astype(np.float64), c_va)
        err = (res["false_negatives"] * 2 + res["false_positives"]) / max(len(c_va), 1)
        return {"val_accuracy": res["accuracy"], "val_fnr": res["fnr"], "val_loss": err}

    loop = LoopConfig(epochs=cfg.epochs_per_round, batch_size=cfg.batch_size, lr=cfg.lr,
                      patience=cfg.epochs_per_round + 1, minutes=cfg.minutes_per_round,
                      seed=cfg.seed * 1000 + r, device=cfg.device)
    ckpt_cfg = {"refine_round": r, "refine": cfg.to_dict() | {"minutes_per_round": None},
                "start_model_arrays_sha256": arrays_digest(current.meta),
                "refine_data_shards": [s["sha256"] for s in
                                       read_manifest(ddir)["shards"]][: r + 1]}
    t0 = time.perf_counter()

    def on_epoch(state: LoopState, met: dict[str, float]) -> None:
        progress(f"  epoch {state.epoch}: train loss {met['train_loss']:.4g}, "
                 f"val acc {met['val_accuracy']:.4f}, val FNR {met['val_fnr']:.4f}")

    state = train_loop(net, loss_fn, (qt, tgt), val_metric, loop,
                       checkpoint=out.with_name(out.name + ".ckpt.npz"),
                       config_for_ckpt=ckpt_cfg, on_epoch=on_epoch)
    exported = net.cpu().export()
    info = {"round": r, "epochs_run": state.epoch, "best_epoch": state.best_epoch,
            "stopped": state.stopped, "seconds_this_run": time.perf_counter() - t0,
            "train_rows": len(q_tr), "new_rows": len(q_new),
            "replay_rows": len(q_rep), "val_rows": len(q_va),
            "history": state.history, "device": str(dev), "torch_version": torch.__version__}
    meta = json.loads(json.dumps(current.meta))
    for k in ("array_sha256", "meta_sha256", "format", "format_version", "certification"):
        meta.pop(k, None)  # the certification (and metrics) of the start model do not carry over
    meta["metrics"] = {}
    meta["refinement_round"] = info
    meta["toolkit_version"] = __version__
    write_model_file(out, mlp_to_arrays(exported), meta)
    return info

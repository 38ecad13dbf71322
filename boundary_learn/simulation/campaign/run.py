"""Running episodes (one :class:`~boundary_learn.simulation.spec.RunSpec` each) and the campaign:
model checks and copies, the process pool, ``campaign.json``."""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.errors import ConfigError
from boundary_learn.robot.assets import sha256_file
from boundary_learn.simulation.models import ModelNotFoundError
from boundary_learn.simulation.spec import (
    RunSpec,
)

if TYPE_CHECKING:
    pass
from boundary_learn.simulation.campaign.aggregate import (
    _flags,
    _summary,
    aggregate,
)
from boundary_learn.simulation.campaign.config import (
    CampaignConfig,
    CampaignMismatchError,
    Episode,
)
from boundary_learn.simulation.campaign.draw import (
    _draw,
    _episode_tools,
    _Tools,
    episode_models,
    episode_variant,
    target_feasibility,
)
from boundary_learn.simulation.campaign.folder import (
    CampaignFolder,
    _clear_campaign,
    _write_json,
    check_campaign_folder,
    episode_dir,
    read_episode,
)

__all__ = ['episode_spec', 'prepare_campaign', 'run_campaign', 'run_episode']


def run_episode(config: CampaignConfig, index: int, out: str | Path | None = None,
                *, model_dir: str | Path | None = None,
                fingerprint: dict[str, Any] | None = None) -> dict[str, Any]:
    """Draw and simulate episode ``index``; return its metrics (and write
    ``out/episode-NNNN/{log.npz, metrics.json}`` when ``out`` is given).

    Args:
        config: the campaign.
        index: episode index (≥ 0).
        out: campaign folder, or None to write nothing.
        model_dir: folder holding the models under the profile's file names (default: the
            config's files; :func:`run_campaign` passes its ``out/models`` copies).
        fingerprint: the campaign's :meth:`CampaignConfig.fingerprint`, recorded in the
            episode's metrics (``campaign_fingerprint``): a campaign folder whose
            ``campaign.json`` is damaged is rebuilt from its episodes with it.
    """
    from boundary_learn.simulation.output import _jsonable
    from boundary_learn.simulation.runner import simulate

    t0 = time.perf_counter()
    config.validate()
    models = episode_models(config, model_dir)
    tools = _episode_tools(config, models)
    ep = _draw(config, index, tools)
    res = simulate(episode_spec(config, index, ep, tools, models))
    metrics = dict(res.metrics)
    log = res.log
    metrics["truth_source"] = "simulate() per-step metrics"
    metrics["episode"] = ep.describe()
    metrics["target"] = target_feasibility(config, tools, ep)
    metrics["flags"] = _flags(metrics)
    metrics["arm_limits"] = tools.limits.to_dict()
    metrics["wall_s"] = time.perf_counter() - t0
    if fingerprint is not None:
        metrics["campaign_fingerprint"] = fingerprint
    metrics = _jsonable(metrics)
    if out is not None:
        d = episode_dir(out, index)
        d.mkdir(parents=True, exist_ok=True)
        tmp_log = d / f".log.{os.getpid()}.tmp.npz"
        np.savez_compressed(tmp_log, **log)  # type: ignore[arg-type]
        os.replace(tmp_log, d / "log.npz")  # atomic: a crash never leaves half a log
        tmp = d / ".metrics.json.tmp"
        tmp.write_text(json.dumps(metrics, indent=2) + "\n")
        os.replace(tmp, d / "metrics.json")  # written last: marks the episode finished
    return metrics


def episode_spec(config: CampaignConfig, index: int, ep: Episode, tools: _Tools,
                 models: dict[str, Path]) -> RunSpec:
    """The :class:`~boundary_learn.simulation.spec.RunSpec` of episode ``index``: its drawn
    scenario on the campaign's profile and robot objects, the model files by path, its plant
    variant (:func:`episode_variant`) and the campaign's added constraints."""
    return RunSpec(ep.scenario, profile=tools.profile, robot=tools.robot, model_dir=None,
                   sca_model=models["sca"], jsdf_model=models["jsdf"], plant=config.plant,
                   variant=episode_variant(config, index), constraints=config.constraints,
                   observer_gain=config.observer_gain,
                   external_torque_estimate=config.known_push, ground_truth=tools.gt,
                   log_every=config.log_every)


# --------------------------------------------------------------------------- the campaign
def _copy_models(paths: dict[str, Path], dst: Path, profile: Any) -> None:
    """Copy the model files into ``dst`` under the profile's file names."""
    dst.mkdir(parents=True, exist_ok=True)
    for which, p in paths.items():
        name = profile.model_file(which)
        target = dst / name
        if target.is_file() and sha256_file(target) == sha256_file(p):
            continue
        tmp = dst / f".{name}.{os.getpid()}.tmp"
        shutil.copyfile(p, tmp)
        os.replace(tmp, target)


def _check_models(config: CampaignConfig) -> dict[str, Path]:
    """The model files, checked to exist and to be the robot's (user errors otherwise)."""
    from boundary_learn import load_model

    paths = config.model_paths()
    robot = config.robot_profile().robot()
    for which, p in paths.items():
        if not p.is_file():
            hint = (f"--{which}-model" if getattr(config, f"{which}_model") else "--model-dir")
            raise ModelNotFoundError(f"model file {p} not found (the campaign needs the "
                                     f"{which.upper()} model); check {hint}")
        m = load_model(p, robot=robot, joint_names=list(robot.joint_names))
        if getattr(m, "kind", which) != which:
            raise ConfigError(f"{p} holds a {m.kind!r} model, expected {which!r}")
    return paths


def usable_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


def _worker(config: CampaignConfig, index: int, out: str, model_dir: str,
            fingerprint: dict[str, Any] | None = None) -> tuple[int, dict[str, Any]]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return index, run_episode(config, index, out, model_dir=model_dir, fingerprint=fingerprint)


def prepare_campaign(config: CampaignConfig, out: str | Path, *, force: bool = False
                     ) -> tuple[dict[str, Path], dict[str, Any], CampaignFolder]:
    """Every check of :func:`run_campaign`, nothing written: (model paths, fingerprint, what the
    folder holds). Raises what :func:`run_campaign` raises before its first write."""
    config.validate()
    paths = _check_models(config)
    sha = {k: sha256_file(p) for k, p in paths.items()}
    fp = config.fingerprint(sha)
    n = config.robot_profile().robot().n_joints
    return paths, fp, check_campaign_folder(out, fp, config.episodes, force=force, n_joints=n)


def run_campaign(config: CampaignConfig, out: str | Path, *, force: bool = False,
                 progress: Callable[[int, int, dict[str, Any] | None], None] | None = None,
                 warn: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run (or resume) a campaign into ``out``; return ``campaign.json``'s content.

    The folder is validated before anything in it is written (:func:`check_campaign_folder`):
    damaged episodes are re-run (one ``warn`` line names them), finished ones kept; a damaged
    ``campaign.json`` is rebuilt from the episodes or refused. ``campaign.json`` is rewritten
    only when the run is complete (a new campaign gets a ``"running"`` header first), atomically.

    Args:
        config: what to draw and run (validated here).
        out: campaign folder (created). Finished episodes in it are kept and skipped.
        force: delete a different campaign found in ``out`` instead of refusing.
        progress: called as ``progress(done, total, episode_summary)`` once before the first
            episode (summary None) and after each finished one.
        warn: called with one line per warning (damaged episodes, a rebuilt campaign.json);
            default :func:`warnings.warn`.

    Raises:
        ConfigError: bad values. ModelNotFoundError / RobotMismatchError: model files.
        CampaignMismatchError: ``out`` holds another campaign (and not ``force``), or a damaged
            one that cannot be rebuilt.
    """
    if warn is None:
        import warnings

        def warn(msg: str) -> None:
            warnings.warn(msg, stacklevel=3)

    out = Path(out)
    paths, fp, folder = prepare_campaign(config, out, force=force)
    # ---- every check passed: from here on the folder is written
    if folder.state == "replace":
        _clear_campaign(out)
    if folder.note:
        warn(folder.note)
    line = folder.damaged_line()
    if line:
        warn(line)
    out.mkdir(parents=True, exist_ok=True)
    _copy_models(paths, out / "models", config.robot_profile())
    model_dir = out / "models"
    t0 = time.perf_counter()
    header = {"config": config.to_dict(), "fingerprint": fp, "status": "running",
              "models": {k: str(p) for k, p in paths.items()}}
    if folder.state != "resume":  # a finished campaign.json stays until this run is complete
        _write_json(out / "campaign.json", header)
    todo = folder.todo(config.episodes)
    for i in todo:
        if i in folder.damaged:  # no longer "finished" until its rerun writes metrics.json
            (episode_dir(out, i) / "metrics.json").unlink(missing_ok=True)
    done = config.episodes - len(todo)
    if progress:
        progress(done, config.episodes, None)
    workers = max(1, min(config.workers, usable_cpus(), len(todo) or 1))
    if workers == 1 or len(todo) <= 1:
        for i in todo:
            m = run_episode(config, i, out, model_dir=model_dir, fingerprint=fp)
            done += 1
            if progress:
                progress(done, config.episodes, _summary(m))
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(_worker, config, i, str(out), str(model_dir), fp) for i in todo]
            for fu in as_completed(futs):
                _, m = fu.result()
                done += 1
                if progress:
                    progress(done, config.episodes, _summary(m))
    n_joints = config.robot_profile().robot().n_joints
    metrics: list[dict[str, Any]] = []
    for i in range(config.episodes):
        mi, why = read_episode(out, i, n_joints)
        if mi is None:  # pragma: no cover - written by this run a moment ago
            raise CampaignMismatchError(f"{episode_dir(out, i)}: {why or 'not written'} after "
                                        "the run (was the folder changed meanwhile?); re-run "
                                        "the same command")
        metrics.append(mi)
    summaries = [_summary(m) for m in metrics]
    agg = aggregate(summaries)
    prof = config.robot_profile()
    limits = prof.arm_limits().to_dict()
    result = dict(header, status="finished", seed=config.seed, aggregate=agg, arm_limits=limits,
                  robot=prof.name,
                  episodes=summaries, workers_used=workers, ran_episodes=len(todo),
                  runtime_s=time.perf_counter() - t0,
                  truth_source=sorted({m["truth_source"] for m in metrics}))
    _write_json(out / "campaign.json", result)
    return result

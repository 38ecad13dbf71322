"""The campaign folder: episode files, their validation, resume and rebuild
(:func:`check_campaign_folder`)."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    pass
from boundary_learn.simulation.campaign.config import (
    CampaignMismatchError,
)

__all__ = ['CampaignFolder', 'check_campaign_folder', 'episode_dir', 'read_episode']


def episode_dir(out: str | Path, index: int) -> Path:
    """``out/episode-NNNN``."""
    return Path(out) / f"episode-{index:04d}"


#: Keys every finished episode's metrics.json has (what the campaign's summary reads).
_EPISODE_KEYS = ("episode", "flags", "steps", "qp_fallback_steps", "truth_source")


#: Flags every finished episode's metrics.json has (:func:`_flags`).
_FLAG_KEYS = ("true_self_collision", "sphere_penetration", "joint_limit_violation",
              "velocity_limit_violation", "acceleration_limit_violation",
              "torque_limit_violation", "torque_rate_violation", "reflex", "settled", "fallback")


#: Arrays every episode's log.npz has.
_LOG_KEYS = ("t", "q", "dq", "tau")


def _read_json(p: Path) -> tuple[Any, str | None]:
    """(content, None), or (None, what is wrong: "empty", "not valid JSON (…)", …)."""
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        return None, "not text"
    except OSError as e:
        return None, f"unreadable ({e.strerror or e})"
    if not text.strip():
        return None, "empty"
    try:
        return json.loads(text), None
    except json.JSONDecodeError as e:
        return None, f"not valid JSON ({e.msg} at byte {e.pos}: truncated?)"


def read_episode(out: str | Path, index: int, n_joints: int | None = None
                 ) -> tuple[dict[str, Any] | None, str | None]:
    """Episode ``index`` of the campaign in ``out``: ``(metrics, None)`` when it is finished and
    intact, ``(None, None)`` when it was not run (no ``metrics.json``), ``(None, why)`` when it
    is damaged: ``metrics.json`` does not parse or lacks what the summary needs, or ``log.npz``
    is missing, does not open, fails its CRC or lacks its arrays (``t``, ``q``, ``dq``, ``tau``;
    ``q`` with ``n_joints`` columns when given)."""
    d = episode_dir(out, index)
    mp = d / "metrics.json"
    if not mp.exists():
        return None, None
    m, why = _read_json(mp)
    if why is not None:
        return None, f"metrics.json is {why}"
    if not isinstance(m, dict):
        return None, "metrics.json is not a JSON object"
    missing = [k for k in _EPISODE_KEYS if k not in m]
    ep = m.get("episode")
    flags = m.get("flags")
    if missing:
        return None, f"metrics.json lacks {', '.join(missing)}"
    if not isinstance(ep, dict) or ep.get("index") != index or not isinstance(
            ep.get("spheres"), list) or not isinstance(ep.get("pushes"), list):
        return None, "metrics.json describes another episode (or none)"
    if not isinstance(flags, dict) or any(k not in flags for k in _FLAG_KEYS):
        return None, "metrics.json has incomplete violation flags"
    try:
        int(m["steps"]), int(m["qp_fallback_steps"])
    except (TypeError, ValueError):
        return None, "metrics.json has no step counts"
    lp = d / "log.npz"
    if not lp.is_file():
        return None, "log.npz is missing"
    try:
        with np.load(lp, allow_pickle=False) as z:
            absent = [k for k in _LOG_KEYS if k not in z.files]
            if absent:
                return None, f"log.npz lacks {', '.join(absent)}"
            arrays = {k: z[k] for k in z.files}  # reads every member: checks each CRC
    except Exception as e:  # zipfile.BadZipFile, EOFError, ValueError, OSError, ...
        return None, f"log.npz does not open ({type(e).__name__}: {str(e)[:80] or 'truncated'})"
    t, q = arrays["t"], arrays["q"]
    if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.shape[0] or (
            n_joints is not None and q.shape[1] != n_joints):
        return None, "log.npz has inconsistent arrays"
    return m, None


@dataclass
class CampaignFolder:
    """What :func:`check_campaign_folder` found in a campaign folder (nothing written yet).

    Attributes:
        out: the folder.
        state: ``"new"`` (absent or empty), ``"resume"`` (campaign.json of this configuration),
            ``"rebuild"`` (campaign.json damaged or missing; the finished episodes record this
            configuration, or none is finished), ``"replace"`` (another campaign, ``force``).
        finished: indices of the finished, intact episodes (< episodes).
        damaged: index → why, for episodes to re-run.
        note: why campaign.json is rebuilt (``state == "rebuild"``).
    """

    out: Path
    state: str
    finished: list[int]
    damaged: dict[int, str]
    note: str = ""

    def todo(self, episodes: int) -> list[int]:
        """Episodes to run: every index not finished (damaged ones included)."""
        done = set(self.finished)
        return [i for i in range(episodes) if i not in done]

    def damaged_line(self) -> str | None:
        """One warning line naming the damaged episodes (None: none)."""
        if not self.damaged:
            return None
        items = [f"episode-{i:04d} ({why})" for i, why in sorted(self.damaged.items())]
        shown = "; ".join(items[:5]) + (f"; … {len(items) - 5} more" if len(items) > 5 else "")
        return (f"{len(items)} damaged episode(s) in {self.out} will be re-run (finished ones "
                f"are kept): {shown}")


def _episode_indices(out: Path) -> list[int]:
    idx = []
    for p in out.glob("episode-*"):
        tail = p.name.removeprefix("episode-")
        if p.is_dir() and tail.isdigit():
            idx.append(int(tail))
    return sorted(idx)


def _fp_diff(old: Any, new: dict[str, Any]) -> list[str]:
    old = old if isinstance(old, dict) else {}
    return sorted(k for k in set(new) | set(old) if old.get(k) != new.get(k))


def check_campaign_folder(out: str | Path, fingerprint: dict[str, Any], episodes: int, *,
                          force: bool = False, n_joints: int | None = None) -> CampaignFolder:
    """Validate a campaign folder before anything in it is written.

    ``campaign.json`` must be this configuration's (``fingerprint``) — another one is refused
    (:class:`CampaignMismatchError`) unless ``force``. A ``campaign.json`` that is damaged (not
    JSON, truncated, no fingerprint) or missing beside episode folders is rebuilt when the
    finished episodes record this configuration (``campaign_fingerprint`` in their metrics) or
    none is finished; refused otherwise (with what to do). Every episode < ``episodes`` is read
    (:func:`read_episode`): damaged ones are listed for re-running, finished ones kept. A folder
    holding anything else is never touched, not even with ``force``.
    """
    out = Path(out)
    new = json.loads(json.dumps(fingerprint))
    if out.exists() and not out.is_dir():
        raise CampaignMismatchError(f"--out {out} is a file, not a folder; choose another --out")
    if not out.exists() or not any(out.iterdir()):
        return CampaignFolder(out, "new", [], {})
    cj = out / "campaign.json"
    indices = _episode_indices(out)
    if not cj.exists() and not indices:
        raise CampaignMismatchError(
            f"{out} holds files that are not a campaign; --force only replaces a campaign "
            "folder, choose another --out")
    damaged_note = ""
    if cj.exists():
        content, why = _read_json(cj)
        old = content.get("fingerprint") if isinstance(content, dict) else None
        if why is None and not isinstance(old, dict):
            why = "without a configuration fingerprint"
        if why is None:
            if old == new:
                return _episodes_state(out, "resume", new, episodes, n_joints)
            diff = _fp_diff(old, new)
            return _mismatch(out, "a campaign made with another configuration, other models or "
                             f"other code (differs in: {', '.join(diff)})", force, episodes)
        damaged_note = f"{cj} is damaged ({why})"
    else:
        damaged_note = f"{cj} is missing beside {len(indices)} episode folder(s)"
    # campaign.json damaged or missing: recover the configuration from the episodes
    recorded: list[Any] = []
    unrecorded = 0
    for i in indices:
        m, _why = read_episode(out, i, n_joints)
        if m is None:
            continue
        fp = m.get("campaign_fingerprint")
        if isinstance(fp, dict):
            recorded.append(fp)
        else:
            unrecorded += 1
    others = [fp for fp in recorded if fp != new]
    if others:
        diff = _fp_diff(others[0], new)
        return _mismatch(out, f"a campaign made with another configuration ({damaged_note}; "
                         f"its episodes differ in: {', '.join(diff)})", force, episodes)
    if unrecorded:
        if force:
            return _mismatch(out, damaged_note, True, episodes)
        raise CampaignMismatchError(
            f"{damaged_note}, and its {unrecorded} finished episode(s) do not record which "
            "configuration made them, so campaign.json cannot be rebuilt: restore campaign.json, "
            "choose another --out, or pass --force to delete the episodes and start over")
    how = (f"rebuilt from its {len(recorded)} finished episode(s) (same configuration)"
           if recorded else "no episode was finished: starting the campaign afresh")
    st = _episodes_state(out, "rebuild", new, episodes, n_joints)
    st.note = f"{damaged_note}: {how}"
    return st


def _episodes_state(out: Path, state: str, fp: dict[str, Any], episodes: int,
                    n_joints: int | None) -> CampaignFolder:
    finished: list[int] = []
    damaged: dict[int, str] = {}
    for i in range(episodes):
        if not episode_dir(out, i).exists():
            continue
        m, why = read_episode(out, i, n_joints)
        if m is not None:
            rec = m.get("campaign_fingerprint")
            if isinstance(rec, dict) and rec != fp:
                damaged[i] = "made with another configuration"
            else:
                finished.append(i)
        elif why is not None:
            damaged[i] = why
    return CampaignFolder(out, state, finished, damaged)


def _mismatch(out: Path, what: str, force: bool, episodes: int) -> CampaignFolder:
    if not force:
        raise CampaignMismatchError(
            f"{out} holds {what}; use another --out, or --force to delete it and start over")
    return CampaignFolder(out, "replace", [], {})


def _clear_campaign(out: Path) -> None:
    """Delete a campaign's files from ``out`` (``force``): episodes, models, figures and
    campaign.json — nothing else."""
    for p in out.glob("episode-*"):
        if p.is_dir():
            shutil.rmtree(p)
    for p in (out / "models", out / "figures"):
        if p.is_dir():
            shutil.rmtree(p)
    (out / "campaign.json").unlink(missing_ok=True)


def _write_json(p: Path, obj: Any) -> None:
    from boundary_learn.simulation.output import _jsonable

    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(_jsonable(obj), indent=2) + "\n")
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)

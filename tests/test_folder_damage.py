"""Campaign and report folders that survive damage (issue 21, item 5).

A campaign folder is validated before anything in it is written: every episode's
``metrics.json`` (parses, complete) and ``log.npz`` (opens, every member's CRC, its arrays),
and ``campaign.json``. Damaged episodes are named in one warning line and re-run, finished ones
kept byte for byte; a damaged or missing ``campaign.json`` is rebuilt from the episodes (each
records its campaign's fingerprint) or refused with what to do; a run that fails leaves
``campaign.json`` as it was.

The checks themselves run on fake episodes (no simulation); one real 2-episode campaign of
3-s episodes (made once per module) is damaged in copies and resumed through the CLI.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn_cli.main import app

pytest.importorskip("mujoco")

DURATION = "3"  # the report's --quick episodes (the shortest allowed: 2.8 s)
FLAGS = ("true_self_collision", "sphere_penetration", "joint_limit_violation",
         "velocity_limit_violation", "acceleration_limit_violation", "torque_limit_violation",
         "torque_rate_violation", "reflex", "settled", "fallback")
FP = {"seed": 0, "code_sha256": "x"}


def _cli(*args: str):
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})


def _sha(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _errors(r) -> list[str]:
    return [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]


def _warnings(r) -> list[str]:
    return [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]


def _truncate(p: Path, keep: float = 0.5) -> None:
    b = p.read_bytes()
    p.write_bytes(b[: int(len(b) * keep)])


def _fake_episode(out: Path, i: int, fingerprint: dict[str, Any] | None = FP,
                  **metrics: Any) -> Path:
    d = out / f"episode-{i:04d}"
    d.mkdir(parents=True, exist_ok=True)
    m: dict[str, Any] = {"episode": {"index": i, "kind": "workspace", "spheres": [],
                                     "pushes": []},
                         "flags": dict.fromkeys(FLAGS, False), "steps": 10,
                         "qp_fallback_steps": 0, "truth_source": "fake", **metrics}
    if fingerprint is not None:
        m["campaign_fingerprint"] = fingerprint
    (d / "metrics.json").write_text(json.dumps(m))
    np.savez_compressed(d / "log.npz", t=np.zeros(4), q=np.zeros((4, 7)), dq=np.zeros((4, 7)),
                        tau=np.zeros((4, 7)))
    return d


# ------------------------------------------------------------------ the checks (no simulation)
def test_read_episode_names_every_kind_of_damage(tmp_path: Path) -> None:
    from boundary_learn.simulation.campaign import read_episode

    assert read_episode(tmp_path, 0) == (None, None)  # never run
    d = _fake_episode(tmp_path, 0)
    m, why = read_episode(tmp_path, 0, n_joints=7)
    assert why is None and m is not None and m["steps"] == 10
    assert read_episode(tmp_path, 0, n_joints=6)[1] == "log.npz has inconsistent arrays"
    cases: dict[str, tuple[Any, str]] = {
        "truncated metrics": (lambda: _truncate(d / "metrics.json"), "not valid JSON"),
        "empty metrics": (lambda: (d / "metrics.json").write_text(""), "is empty"),
        "metrics a list": (lambda: (d / "metrics.json").write_text("[]"), "not a JSON object"),
        "metrics without flags": (lambda: (d / "metrics.json").write_text(
            json.dumps({k: v for k, v in json.loads((d / "metrics.json").read_text()).items()
                        if k != "flags"})), "lacks flags"),
        "another episode's metrics": (lambda: shutil.copy(
            _fake_episode(tmp_path / "o", 3) / "metrics.json", d / "metrics.json"),
            "another episode"),
        "truncated log": (lambda: _truncate(d / "log.npz"), "log.npz does not open"),
        "log missing": (lambda: (d / "log.npz").unlink(), "log.npz is missing"),
        "log without tau": (lambda: np.savez(d / "log.npz", t=np.zeros(2), q=np.zeros((2, 7)),
                                             dq=np.zeros((2, 7))), "log.npz lacks tau"),
    }
    for name, (damage, needle) in cases.items():
        _fake_episode(tmp_path, 0)
        damage()
        m, why = read_episode(tmp_path, 0, n_joints=7)
        assert m is None and why is not None and needle in why, (name, why)
    # a flipped byte inside a compressed member: the zip's CRC-32 catches it
    _fake_episode(tmp_path, 0)
    np.savez_compressed(d / "log.npz", t=np.arange(4000.0), q=np.ones((4000, 7)),
                        dq=np.ones((4000, 7)), tau=np.ones((4000, 7)))
    b = bytearray((d / "log.npz").read_bytes())
    b[len(b) // 3] ^= 0xFF
    (d / "log.npz").write_bytes(bytes(b))
    m, why = read_episode(tmp_path, 0, n_joints=7)
    assert m is None and why is not None and "log.npz does not open" in why


def test_check_campaign_folder_states(tmp_path: Path) -> None:
    from boundary_learn.simulation.campaign import CampaignMismatchError, check_campaign_folder

    assert check_campaign_folder(tmp_path / "none", FP, 3).state == "new"
    out = tmp_path / "c"
    for i in range(3):
        _fake_episode(out, i)
    (out / "campaign.json").write_text(json.dumps({"fingerprint": FP, "status": "finished"}))
    st = check_campaign_folder(out, FP, 3, n_joints=7)
    assert (st.state, st.finished, st.damaged) == ("resume", [0, 1, 2], {})
    _truncate(out / "episode-0001" / "metrics.json")
    (out / "episode-0002" / "log.npz").unlink()
    st = check_campaign_folder(out, FP, 4, n_joints=7)
    assert st.finished == [0] and set(st.damaged) == {1, 2} and st.todo(4) == [1, 2, 3]
    line = st.damaged_line()
    assert line is not None and "2 damaged episode(s)" in line
    assert "episode-0001 (metrics.json is not valid JSON" in line
    assert "episode-0002 (log.npz is missing)" in line
    # campaign.json damaged: rebuilt from the episodes that record this configuration
    _truncate(out / "campaign.json")
    st = check_campaign_folder(out, FP, 3, n_joints=7)
    assert st.state == "rebuild" and st.finished == [0] and "rebuilt from its 1" in st.note
    (out / "campaign.json").unlink()
    st = check_campaign_folder(out, FP, 3, n_joints=7)
    assert st.state == "rebuild" and "campaign.json is missing" in st.note
    # ... refused when they record another one, or none
    with pytest.raises(CampaignMismatchError, match=r"another configuration.*differ in: seed"):
        check_campaign_folder(out, dict(FP, seed=1), 3, n_joints=7)
    _fake_episode(out, 0, fingerprint=None)
    (out / "campaign.json").write_text('{"fingerprint": {"seed"')
    with pytest.raises(CampaignMismatchError, match=r"do not record.*restore campaign\.json"):
        check_campaign_folder(out, FP, 3, n_joints=7)
    assert check_campaign_folder(out, FP, 3, force=True).state == "replace"
    # a campaign.json of another configuration (intact) is the old refusal
    (out / "campaign.json").write_text(json.dumps({"fingerprint": dict(FP, seed=5)}))
    with pytest.raises(CampaignMismatchError, match="differs in: seed"):
        check_campaign_folder(out, FP, 3)
    # anything else is never touched, not even with force
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(CampaignMismatchError, match="not a campaign"):
        check_campaign_folder(other, FP, 1, force=True)
    with pytest.raises(CampaignMismatchError, match="is a file"):
        check_campaign_folder(other / "notes.txt", FP, 1, force=True)


def test_episode_of_another_configuration_in_a_resumed_folder_is_rerun(tmp_path: Path) -> None:
    from boundary_learn.simulation.campaign import check_campaign_folder

    _fake_episode(tmp_path, 0)
    _fake_episode(tmp_path, 1, fingerprint=dict(FP, seed=9))
    _fake_episode(tmp_path, 2, fingerprint=None)  # written before episodes recorded it: kept
    (tmp_path / "campaign.json").write_text(json.dumps({"fingerprint": FP}))
    st = check_campaign_folder(tmp_path, FP, 3, n_joints=7)
    assert st.finished == [0, 2] and st.damaged == {1: "made with another configuration"}


# ------------------------------------------------------------------ a real campaign, damaged
@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> dict[str, Any]:
    """A finished 2-episode Panda campaign (bundled models), made once."""
    out = tmp_path_factory.mktemp("damage") / "camp"
    args = ["campaign", "--episodes", "2", "--seed", "5", "--duration", DURATION, "--out"]
    r = _cli(*args, str(out), "--json")
    assert r.exit_code == 0, r.output
    c = json.loads((out / "campaign.json").read_text())
    assert c["status"] == "finished" and len(c["episodes"]) == 2
    for i in range(2):
        m = json.loads((out / f"episode-{i:04d}" / "metrics.json").read_text())
        assert m["campaign_fingerprint"] == c["fingerprint"]
    return {"out": out, "args": args, "campaign": c}


def _copy(campaign: dict[str, Any], tmp_path: Path) -> Path:
    dst = tmp_path / "camp"
    shutil.copytree(campaign["out"], dst)
    return dst


def _resume(campaign: dict[str, Any], out: Path, *extra: str):
    return _cli(*campaign["args"], str(out), "--json", *extra)


def test_damaged_episodes_are_named_rerun_and_finished_ones_kept(campaign: dict[str, Any],
                                                                   tmp_path: Path) -> None:
    out = _copy(campaign, tmp_path)
    kept = _sha(out / "episode-0000")
    _truncate(out / "episode-0001" / "metrics.json")
    r = _resume(campaign, out)
    assert r.exit_code == 0, r.output
    w = _warnings(r)
    assert len(w) == 1 and "1 damaged episode(s)" in w[0], r.stderr
    assert "episode-0001 (metrics.json is not valid JSON" in w[0]
    assert json.loads(r.stdout)["ran_episodes"] == 1
    assert _sha(out / "episode-0000") == kept  # the finished episode is untouched
    c = json.loads((out / "campaign.json").read_text())
    assert c["status"] == "finished" and c["aggregate"] == campaign["campaign"]["aggregate"]
    # the rerun reproduces the episode (seeded): same summary as the undamaged campaign
    assert c["episodes"][1]["max_joint_speed_ratio"] == \
        campaign["campaign"]["episodes"][1]["max_joint_speed_ratio"]
    # a truncated log.npz is found too (it went undetected before)
    kept = _sha(out / "episode-0001")
    _truncate(out / "episode-0000" / "log.npz")
    r = _resume(campaign, out)
    assert r.exit_code == 0, r.output
    assert any("episode-0000 (log.npz does not open" in ln for ln in _warnings(r)), r.stderr
    assert json.loads(r.stdout)["ran_episodes"] == 1
    assert _sha(out / "episode-0001") == kept
    with np.load(out / "episode-0000" / "log.npz") as z:
        assert z["q"].shape[1] == 7
    assert not [p for p in out.rglob("*.tmp*")]  # atomic writes leave no temporary files


def test_damaged_campaign_json_is_rebuilt_from_the_episodes(campaign: dict[str, Any],
                                                            tmp_path: Path) -> None:
    out = _copy(campaign, tmp_path)
    eps = _sha(out / "episode-0000") | {"1": str(_sha(out / "episode-0001"))}
    _truncate(out / "campaign.json", 0.25)
    r = _resume(campaign, out)
    assert r.exit_code == 0, r.output
    w = _warnings(r)
    assert len(w) == 1 and "campaign.json is damaged (not valid JSON" in w[0], r.stderr
    assert "rebuilt from its 2 finished episode(s)" in w[0]
    assert json.loads(r.stdout)["ran_episodes"] == 0  # nothing re-run, nothing deleted
    assert _sha(out / "episode-0000") | {"1": str(_sha(out / "episode-0001"))} == eps
    c = json.loads((out / "campaign.json").read_text())
    assert c["aggregate"] == campaign["campaign"]["aggregate"]
    assert c["fingerprint"] == campaign["campaign"]["fingerprint"]
    (out / "campaign.json").unlink()  # missing altogether: the same
    r = _resume(campaign, out)
    assert r.exit_code == 0 and "campaign.json is missing" in r.stderr, r.output
    assert json.loads((out / "campaign.json").read_text())["status"] == "finished"


def test_unrecoverable_campaign_json_is_refused_and_nothing_changes(campaign: dict[str, Any],
                                                                    tmp_path: Path) -> None:
    out = _copy(campaign, tmp_path)
    for i in range(2):  # episodes written before they recorded their campaign
        mp = out / f"episode-{i:04d}" / "metrics.json"
        m = json.loads(mp.read_text())
        del m["campaign_fingerprint"]
        mp.write_text(json.dumps(m))
    _truncate(out / "campaign.json")
    before = _sha(out)
    r = _resume(campaign, out)
    assert r.exit_code == 2, r.output
    (err,) = _errors(r)
    assert "campaign.json is damaged" in err and "do not record" in err and "--force" in err
    assert "differs in" not in err  # not "another configuration differs in every key"
    assert _sha(out) == before  # (--force then starts over: check_campaign_folder's "replace")


def test_a_run_that_fails_overwrites_nothing(campaign: dict[str, Any], tmp_path: Path,
                                             monkeypatch) -> None:
    """The issue's data loss: a rerun over a damaged episode crashed after rewriting
    campaign.json (8 921 → 2 121 bytes). Now campaign.json is only rewritten when the run is
    complete, and the finished episode stays."""
    import boundary_learn.simulation.campaign.run as camp  # where run_campaign finds it

    out = _copy(campaign, tmp_path)
    _truncate(out / "episode-0001" / "metrics.json")
    cj = (out / "campaign.json").read_bytes()
    kept = _sha(out / "episode-0000")

    def boom(*_a: Any, **_k: Any) -> dict[str, Any]:
        raise RuntimeError("the simulation crashed")

    monkeypatch.setattr(camp, "run_episode", boom)
    r = _resume(campaign, out)
    assert r.exit_code == 1 and "internal error: RuntimeError" in r.stderr, r.output
    assert (out / "campaign.json").read_bytes() == cj
    assert _sha(out / "episode-0000") == kept
    monkeypatch.undo()
    r = _resume(campaign, out)  # and the next run repairs it
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["ran_episodes"] == 1


def test_report_checks_its_campaign_folder_before_writing(campaign: dict[str, Any],
                                                          tmp_path: Path) -> None:
    """``report --campaign-episodes`` validates out/campaign before the first scenario runs: a
    refused campaign leaves the report folder as it was (it used to fail after every scenario
    had been written)."""
    rep = tmp_path / "rep"
    (rep / "campaign").mkdir(parents=True)
    (rep / "campaign" / "notes.txt").write_text("not a campaign")
    (rep / "report.md").write_text("an earlier report")
    before = _sha(rep)
    r = _cli("report", "--quick", "--force", "--campaign-episodes", "1", "--out", str(rep))
    assert r.exit_code == 2 and "not a campaign" in r.stderr, r.output
    assert _sha(rep) == before


def test_report_resumes_a_damaged_campaign_section(campaign: dict[str, Any],
                                                   tmp_path: Path) -> None:
    """The report's campaign section goes through the same checks: a damaged episode is named
    and re-run, the finished one kept (library API; the CLI passes its warning printer)."""
    from boundary_learn.simulation.campaign_report import campaign_section

    out = _copy(campaign, tmp_path)
    kept = _sha(out / "episode-0001")
    _truncate(out / "episode-0000" / "log.npz")
    lines: list[str] = []
    md = campaign_section(out, 2, seed=5, quick=True, warn=lines.append)
    assert md.startswith("## Randomized safety campaign")
    assert len(lines) == 1 and "episode-0000 (log.npz does not open" in lines[0], lines
    assert _sha(out / "episode-0001") == kept
    assert json.loads((out / "campaign.json").read_text())["ran_episodes"] == 1

"""Bad input and faults (issue 13): one clear line, nothing lost, no silent wrong result.

The table ``CASES`` drives the CLI (typer's ``CliRunner``) with one bad input each, across every
command group, and asserts for every case: the exit code, exactly one ``error:`` line on stderr
containing the expected words (every other stderr line a ``warning:``), no traceback, and that
every file that existed before the command keeps its SHA-256. The tests below the table cover
what needs a real process (worker errors, ``kill -9``), monkeypatched faults (disk full, an
internal bug with and without ``--debug``) and the Python API (``check_limits``, robot sanity,
manifest counts, atomic writes).

Everything is tiny (a few hundred configurations, datasets made once per module).
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn_cli.main import app

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "models"
USED_MODELS = [MODELS / "panda_sca.npz", MODELS / "panda_jsdf.npz"]
runner = CliRunner()


def run(*args: str, env: dict[str, str] | None = None):
    return runner.invoke(app, list(args), env={"COLUMNS": "200", **(env or {})})


def sha_tree(*roots: Path) -> dict[str, str]:
    out = {}
    for root in roots:
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for p in files:
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def assert_one_line_error(r, code: int, needle: str) -> None:
    out = r.output
    assert "Traceback" not in out, out
    assert r.exit_code == code, (r.exit_code, out)
    errs = [ln for ln in r.stderr.splitlines() if ln.strip()]
    error_lines = [ln for ln in errs if ln.startswith("error:")]
    assert len(error_lines) == 1, errs
    assert all(ln.startswith(("error:", "warning:")) for ln in errs), errs
    for word in needle.split("|"):
        assert word.lower() in error_lines[0].lower(), (word, error_lines[0])


# ---------------------------------------------------------------------------------- fixtures
def _urdf(lower: str = "-1.5", upper: str = "1.5", movable: bool = True,
          mesh: str | None = None) -> str:
    j1 = (f'<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>'
          f'<origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>'
          f'<limit lower="{lower}" upper="{upper}" effort="1" velocity="1"/></joint>'
          if movable else
          '<joint name="j1" type="fixed"><parent link="base"/><child link="l1"/>'
          '<origin xyz="0 0 0.1"/></joint>')
    j2 = "revolute" if movable else "fixed"
    geo = f'<mesh filename="{mesh}"/>' if mesh else '<box size="0.05 0.05 0.1"/>'
    return f"""<?xml version="1.0"?>
<robot name="tiny">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.05"/></geometry></collision></link>
  {j1}
  <link name="l1"><collision><origin xyz="0 0 0.1"/><geometry>{geo}</geometry></collision></link>
  <joint name="j2" type="{j2}"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <link name="l2"><collision><origin xyz="0 0 0.1"/><geometry><box size="0.04 0.04 0.2"/>
  </geometry></collision></link>
</robot>"""


def rob_dir(base: Path) -> Path:
    return base / "robots"


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict[str, Any]:
    """Tiny datasets, robot files and pre-existing outputs, made once."""
    import trimesh

    from boundary_learn.robot import RobotModel
    from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision

    base = tmp_path_factory.mktemp("bad_input")
    (base / "robots").mkdir()
    (base / "robots" / "ok.urdf").write_text(_urdf())
    (base / "robots" / "empty.srdf").write_text('<robot name="tiny"/>')
    panda = RobotModel.from_preset("panda")
    ur5 = RobotModel.from_preset("ur5")
    p: dict[str, Any] = {"base": base, "models": MODELS}

    def ds(name: str, robot: Any, **kw: Any) -> str:
        sample_self_collision(robot, SelfCollisionSamplerConfig(**kw), base / name)
        return str(base / name)

    p["sc"] = ds("sc", panda, n=600, strategy="boundary", shard_size=300, seed=1)
    p["uni"] = ds("uni", panda, n=300, distances=True, shard_size=150, seed=2)
    p["nod"] = ds("nod", panda, n=300, shard_size=150, seed=3)
    p["ur5ds"] = ds("ur5ds", ur5, n=100, shard_size=100, seed=4)
    # The UR5 as it was before the robot sanity check: every configuration "collided".
    ur5_raw = RobotModel(dataclasses.replace(ur5.spec, auto_disable=False))
    p["allcol"] = ds("allcol", ur5_raw, n=100, shard_size=100, seed=5)
    tiny = RobotModel.from_urdf(rob_dir(base) / "ok.urdf", rob_dir(base) / "empty.srdf")
    p["allfree"] = ds("allfree", tiny, n=100, shard_size=100, seed=6)
    from boundary_learn.sampling.jsdf import JsdfSamplerConfig, sample_jsdf

    sample_jsdf(tiny, JsdfSamplerConfig(configs=4, points_per_config=20, configs_per_shard=2),
                base / "jsdf")
    p["jsdf"] = str(base / "jsdf")
    for name, edit in {
        "tamp": lambda m: m["counts"].update(collided=m["counts"]["collided"] + 7),
        "tamprows": lambda m: m["counts"].update(rows=m["counts"]["rows"] + 1),
        "incomplete": lambda m: m.update(complete=False),
        "jsdftamp": lambda m: m["counts"]["distance_histogram_per_link"]["l1"].update(
            {"<0 (inside)": 0}),
    }.items():
        shutil.copytree(p["jsdf" if name.startswith("jsdf") else "nod"], base / name)
        mp = base / name / "manifest.json"
        m = json.loads(mp.read_text())
        edit(m)
        mp.write_text(json.dumps(m))
        p[name] = str(base / name)
    shutil.copytree(p["nod"], base / "corrupt")
    sh = base / "corrupt" / "shard-00000.npy"
    b = bytearray(sh.read_bytes())
    b[-5] ^= 0xFF
    sh.write_bytes(bytes(b))
    p["corrupt"] = str(base / "corrupt")
    (base / "badjson").mkdir()
    (base / "badjson" / "manifest.json").write_text("{not json")
    p["badjson"] = str(base / "badjson")
    (base / "notds").mkdir()
    (base / "notds" / "notes.txt").write_text("hello")
    p["notds"] = str(base / "notds")
    # Robot files.
    rob = rob_dir(base)
    (rob / "nan.urdf").write_text(_urdf(lower="nan"))
    (rob / "inv.urdf").write_text(_urdf(lower="1", upper="-1"))
    (rob / "fixed.urdf").write_text(_urdf(movable=False))
    (rob / "broken.urdf").write_text("<robot name='x'><link name=")
    (rob / "nomesh.urdf").write_text(_urdf(mesh="missing_mesh.stl"))
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.1))
    box.update_faces(np.arange(len(box.faces) - 2))
    box.export(rob / "open.stl")
    (rob / "open.urdf").write_text(_urdf(mesh="open.stl"))
    # A box with a fin triangle on one edge: non-manifold, so no repair can close it.
    full = trimesh.creation.box(extents=(0.05, 0.05, 0.1))
    e = full.edges_unique[0]
    trimesh.Trimesh(np.vstack([full.vertices, [[0.06, 0.06, 0.08]]]),
                    np.vstack([full.faces, [[e[0], e[1], len(full.vertices)]]]),
                    process=False).export(rob / "fin.stl")
    (rob / "fin.urdf").write_text(_urdf(mesh="fin.stl"))
    for k in ("ok", "nan", "inv", "fixed", "broken", "nomesh", "open", "fin"):
        p[f"{k}_urdf"] = str(rob / f"{k}.urdf")
    p["empty_srdf"] = str(rob / "empty.srdf")
    p["ur5_srdf"] = str(ur5.srdf_path)
    # Robot profiles: a valid UR5 copy, one that is not TOML, one with a bad key.
    from boundary_learn.robot.profile import RobotProfile

    RobotProfile.bundled("ur5").save(rob / "ur5.toml")
    (rob / "notoml.toml").write_text("name = [unclosed\n")
    (rob / "badkey.toml").write_text('name = "x"\nurdf = "x.urdf"\n[limits]\nspeed = [1.0]\n')
    for k in ("ur5", "notoml", "badkey"):
        p[f"{k}_profile"] = str(rob / f"{k}.toml")
    # Pre-existing outputs that must survive.
    (base / "existing.npz").write_bytes(b"precious model bytes")
    p["existing_model"] = str(base / "existing.npz")
    (base / "existing.srdf").write_text("<robot name='precious'/>")
    p["existing_srdf"] = str(base / "existing.srdf")
    (base / "full").mkdir()
    (base / "full" / "metrics.json").write_text('{"earlier": "run"}')
    p["full"] = str(base / "full")
    (base / "afile").write_text("a plain file")
    p["afile"] = str(base / "afile")
    (base / "ck").mkdir()
    (base / "ck" / "m.npz.ckpt.npz").write_bytes(b"PK\x03\x04 truncated checkpoint")
    p["ck_out"] = str(base / "ck" / "m.npz")
    _damaged_files(base, p)
    return p


def _fake_episode(d: Path, index: int, fingerprint: dict[str, Any] | None = None) -> None:
    """A finished-looking campaign episode (metrics.json + log.npz) without running it."""
    flags = ("true_self_collision", "sphere_penetration", "joint_limit_violation",
             "velocity_limit_violation", "acceleration_limit_violation",
             "torque_limit_violation", "torque_rate_violation", "reflex", "settled", "fallback")
    d.mkdir(parents=True, exist_ok=True)
    m: dict[str, Any] = {"episode": {"index": index, "kind": "workspace", "spheres": [],
                                     "pushes": []},
                         "flags": dict.fromkeys(flags, False), "steps": 3000,
                         "qp_fallback_steps": 0, "truth_source": "fake"}
    if fingerprint is not None:
        m["campaign_fingerprint"] = fingerprint
    (d / "metrics.json").write_text(json.dumps(m))
    np.savez_compressed(d / "log.npz", t=np.zeros(3), q=np.zeros((3, 7)), dq=np.zeros((3, 7)),
                        tau=np.zeros((3, 7)))


def _damaged_files(base: Path, p: dict[str, Any]) -> None:
    """Damaged files of every kind the toolkit reads (issue 21): models, shards, manifests,
    profiles, logs, campaign and report folders."""
    from boundary_learn.robot.assets import example_robot_data_root

    dmg = base / "damaged"
    dmg.mkdir()
    sca = (MODELS / "panda_sca.npz").read_bytes()
    (dmg / "trunc_sca.npz").write_bytes(sca[: len(sca) // 2])
    flipped = bytearray(sca)
    flipped[len(sca) // 2] ^= 0xFF
    (dmg / "flip_sca.npz").write_bytes(bytes(flipped))
    (dmg / "empty.npz").write_bytes(b"")
    (dmg / "cert_sca.npz").write_bytes(sca)  # carries a certification over 100 000 points
    np.save(dmg / "array.npy", np.zeros(3))
    np.savez(dmg / "notmodel.npz", w=np.zeros(3))  # an .npz that is not a model file
    log = dmg / "log.npz"
    np.savez_compressed(log, t=np.arange(50) * 1e-3, q=np.zeros((50, 7)))
    b = log.read_bytes()
    (dmg / "trunc_log.npz").write_bytes(b[: len(b) // 2])
    np.savez_compressed(dmg / "noq_log.npz", t=np.arange(5) * 1e-3)
    np.savez_compressed(dmg / "badq_log.npz", q=np.zeros((5, 3)))
    for k in ("trunc_sca", "flip_sca", "empty", "cert_sca", "notmodel", "trunc_log",
              "noq_log", "badq_log"):
        p[k] = str(dmg / f"{k}.npz")
    p["array_npy"] = str(dmg / "array.npy")
    # datasets: a truncated shard, a missing shard, a manifest that is a list, an edited kind
    for name in ("trunc_shard", "missing_shard", "manifest_list", "manifest_kind",
                 "manifest_noshards"):
        shutil.copytree(p["nod"], dmg / name)
        p[name] = str(dmg / name)
    sh = dmg / "trunc_shard" / "shard-00000.npy"
    sh.write_bytes(sh.read_bytes()[:200])
    (dmg / "missing_shard" / "shard-00001.npy").unlink()
    (dmg / "manifest_list" / "manifest.json").write_text("[1, 2, 3]")
    for name, edit in (("manifest_kind", lambda m: m.update(kind="teleport")),
                       ("manifest_noshards", lambda m: m.update(shards="many"))):
        mp = dmg / name / "manifest.json"
        m = json.loads(mp.read_text())
        edit(m)
        mp.write_text(json.dumps(m))
    # robot profiles (UR5 copies with one bad entry each)
    import copy

    from boundary_learn.robot.profile import RobotProfile, _dump_toml

    erd = example_robot_data_root()
    p["ur5_urdf"] = str(erd / "robots/ur_description/urdf/ur5_robot.urdf")
    ur5 = RobotProfile.bundled("ur5").to_dict()
    rob = rob_dir(base)

    def edited(**changes: Any) -> str:
        d = copy.deepcopy(ur5)
        for k, v in changes.items():
            if v is None:
                d.pop(k, None)
            elif isinstance(v, dict) and isinstance(d.get(k), dict):
                d[k].update(v)
            else:
                d[k] = v
        return _dump_toml(d)

    profiles = {
        "lockstr": edited(locked_joints={"wrist_3_joint": "zero"}),
        "lockbool": edited(locked_joints={"wrist_3_joint": True}),
        "homestr": edited(home=["zero", 0.0, 0.0, 0.0, 0.0, 0.0]),
        "homelen": edited(home=[0.0, 0.0]),
        "urdfdir": edited(urdf=str(rob)),
        "srdfdir": edited(srdf=str(rob)),
        "campstr": edited(campaign={"sa_floor": "high"}),
        "modelpath": edited(models={"sca": "../elsewhere/x.npz"}),
        "badlimit": edited(limits={"velocity": [-1.0, 1.0, 1.0, 1.0, 1.0, 1.0]}),
        "unknownkey": edited(colour="red"),
        "noname": edited(name=None),
    }
    for k, text in profiles.items():
        (dmg / f"{k}.toml").write_text(text)
    (dmg / "binary.toml").write_bytes(b"\x00\xff\xfe\x80 binary")
    for k in (*profiles, "binary"):
        p[f"{k}_profile"] = str(dmg / f"{k}.toml")
    # campaign folders
    trunc = dmg / "camp_trunc"  # campaign.json cut short; the episode does not record its config
    _fake_episode(trunc / "episode-0000", 0)
    (trunc / "campaign.json").write_text('{"config": {"episodes": 1, "seed": 0}, "finger')
    p["camp_trunc"] = str(trunc)
    other = dmg / "camp_other"  # campaign.json of another configuration
    _fake_episode(other / "episode-0000", 0)
    (other / "campaign.json").write_text(json.dumps({"fingerprint": {"seed": 99}}))
    p["camp_other"] = str(other)
    eps_other = dmg / "camp_eps_other"  # campaign.json missing; its episode: another config
    _fake_episode(eps_other / "episode-0000", 0, fingerprint={"seed": 99})
    p["camp_eps_other"] = str(eps_other)
    notcamp = dmg / "rep_notcamp"  # a report folder whose campaign/ holds someone's files
    (notcamp / "campaign").mkdir(parents=True)
    (notcamp / "campaign" / "precious.txt").write_text("keep")
    (notcamp / "report.md").write_text("an earlier report")
    p["rep_notcamp"] = str(notcamp)


@dataclasses.dataclass
class Case:
    id: str
    category: str
    args: list[str]
    needle: str
    code: int = 2
    setup: Callable[[dict[str, Any]], None] | None = None
    absent: str | None = None  # path templates (";"-separated) that must not exist afterwards


def C(id: str, category: str, cmd: str, needle: str, **kw: Any) -> Case:
    return Case(id, category, cmd.split(), needle, **kw)


NEW = "{base}/new_{id}"
CASES = [
    # ---- robot
    C("robot-info-unknown-preset", "file", "robot info --robot r2d2", "unknown robot|r2d2"),
    C("robot-info-missing-urdf", "file", "robot info --urdf {base}/none.urdf",
      "URDF file not found|none.urdf"),
    C("robot-info-broken-urdf", "robot", "robot info --urdf {broken_urdf}",
      "could not parse URDF|broken.urdf"),
    C("robot-info-binary-urdf", "robot", "robot info --urdf {base}/robots/open.stl",
      "not a URDF|open.stl"),
    C("robot-info-srdf-as-urdf", "robot", "robot info --urdf {empty_srdf}",
      "one root link|empty.srdf"),
    C("robot-info-nan-limits", "robot", "robot info --urdf {nan_urdf}", "non-finite limits|j1"),
    C("robot-info-inverted-limits", "robot", "robot info --urdf {inv_urdf}",
      "lower limit 1.0 >= upper|j1"),
    C("robot-info-no-movable-joints", "robot", "robot info --urdf {fixed_urdf}",
      "no movable joints|fixed.urdf"),
    C("robot-info-missing-mesh", "file", "robot info --urdf {nomesh_urdf}",
      "missing_mesh.stl|not found"),
    C("robot-info-srdf-other-robot", "file", "robot info --robot panda --srdf {ur5_srdf}",
      "names links the URDF does not have"),
    C("robot-info-missing-srdf", "file", "robot info --robot panda --srdf {base}/none.srdf",
      "SRDF file not found"),
    C("robot-pairs-existing-srdf", "overwrite", "robot pairs --robot ur5 --out {existing_srdf}",
      "exists|--force"),
    C("robot-pairs-out-is-dir", "overwrite", "robot pairs --robot ur5 --out {full}",
      "is a directory"),
    C("robot-pairs-negative-seed", "option", "robot pairs --out {base}/p.srdf --seed -3",
      "--seed must be >= 0", absent="{base}/p.srdf"),
    C("robot-pairs-zero-samples", "usage", "robot pairs --out {base}/p.srdf --samples 0",
      "--samples", absent="{base}/p.srdf"),
    C("robot-pairs-out-under-file", "os", "robot pairs --out {afile}/x.srdf",
      "cannot write into|afile"),
    # ---- robot options (every stage: --robot NAME | --profile FILE | --urdf X [--srdf Y])
    C("robot-info-robot-and-urdf", "option", "robot info --robot panda --urdf {ok_urdf}",
      "give one of --robot|--robot panda and --urdf"),
    C("robot-info-profile-and-urdf", "option", "robot info --profile {ur5_profile} --urdf "
      "{ok_urdf}", "give one of --robot|--profile"),
    C("robot-info-robot-and-profile", "option", "robot info --robot panda --profile "
      "{ur5_profile}", "give one of --robot|--robot panda and --profile"),
    C("robot-info-profile-missing", "file", "robot info --profile {base}/none.toml",
      "robot profile|none.toml not found|robot init"),
    C("robot-info-profile-not-toml", "file", "robot info --profile {notoml_profile}",
      "notoml.toml is not valid TOML"),
    C("robot-info-profile-bad-key", "file", "robot info --profile {badkey_profile}",
      "badkey.toml|unknown limit 'speed'"),
    C("robot-pairs-profile-missing", "file", "robot pairs --profile {base}/none.toml --out "
      "{base}/p.srdf", "none.toml not found", absent="{base}/p.srdf"),
    C("robot-init-existing", "overwrite", "robot init --urdf {ok_urdf} --out {base}/ex.toml",
      "already exists|--force", setup=lambda e: Path(e["base"], "ex.toml").write_text("x")),
    C("robot-init-missing-urdf", "file", "robot init --urdf {base}/none.urdf --out "
      "{base}/i.toml", "URDF file not found", absent="{base}/i.toml"),
    C("robot-init-bad-ee", "option", "robot init --urdf {ok_urdf} --end-effector nose --out "
      "{base}/i.toml", "--end-effector 'nose'", absent="{base}/i.toml"),
    C("sample-profile-and-urdf", "option", "sample self-collision --profile {ur5_profile} "
      "--urdf {ok_urdf} --n 10 --out " + NEW, "give one of --robot", absent=NEW),
    C("sample-robot-and-profile", "option", "sample self-collision --robot panda --profile "
      "{ur5_profile} --n 10 --out " + NEW, "give one of --robot", absent=NEW),
    C("sample-profile-missing", "file", "sample self-collision --profile {base}/none.toml "
      "--n 10 --out " + NEW, "none.toml not found", absent=NEW),
    C("sample-profile-not-toml", "file", "sample jsdf --profile {notoml_profile} --configs 2 "
      "--out " + NEW, "not valid TOML", absent=NEW),
    C("dataset-profile-other-robot", "file", "dataset info {nod} --profile {ur5_profile}",
      "made for robot"),
    C("dataset-robot-conflict", "option", "dataset info {nod} --robot panda --profile "
      "{ur5_profile}", "give one of --robot"),
    C("train-sca-other-robot", "file", "train sca --data {sc} --robot ur5 --out " + NEW + ".npz",
      "--data|made for robot", absent=NEW + ".npz"),
    C("train-sca-unknown-robot", "file", "train sca --data {sc} --robot r2d2 --out " + NEW
      + ".npz", "unknown robot", absent=NEW + ".npz"),
    C("train-jsdf-not-bundled", "file", "train jsdf --data {jsdf} --out " + NEW + ".npz",
      "robot 'tiny'|not a bundled robot|--profile", absent=NEW + ".npz"),
    C("train-jsdf-other-robot", "file", "train jsdf --data {jsdf} --robot panda --out " + NEW
      + ".npz", "made for robot", absent=NEW + ".npz"),
    C("train-jsdf-robot-conflict", "option", "train jsdf --data {jsdf} --robot panda --urdf "
      "{ok_urdf} --out " + NEW + ".npz", "give one of --robot", absent=NEW + ".npz"),
    C("evaluate-robot-other", "file", "evaluate {models}/panda_sca.npz --data {sc} --robot ur5",
      "trained for robot 'panda'"),
    C("evaluate-profile-missing", "file", "evaluate {models}/panda_sca.npz --data {sc} "
      "--profile {base}/none.toml", "none.toml not found"),
    C("certify-robot-other", "file", "certify {models}/panda_sca.npz --robot ur5 --n 10",
      "trained for robot 'panda'"),
    C("certify-profile-not-toml", "file", "certify {models}/panda_sca.npz --profile "
      "{notoml_profile} --n 10", "not valid TOML"),
    C("certify-robot-conflict", "option", "certify {models}/panda_sca.npz --robot panda "
      "--profile {ur5_profile} --n 10", "give one of --robot"),
    C("refine-robot-other", "file", "refine --model {models}/panda_sca.npz --data {sc} --out "
      + NEW + ".npz --profile {ur5_profile}", "trained for robot 'panda'",
      absent=NEW + ".npz"),
    C("bench-evaluator-model-dir-missing", "file", "bench evaluator --robot ur5 "
      "--model-dir {base}/none", "--model-dir|not found|bundled models"),
    C("certify-out-and-write", "usage", "certify {models}/panda_sca.npz --write --out "
      + NEW + ".npz", "not both", absent=NEW + ".npz"),
    C("certify-bundled-name-unknown", "file", "certify no_such_model --n 10",
      "model file not found|no_such_model"),
    C("bench-jsdf-robot-conflict", "option", "bench jsdf --robot ur5 --profile {ur5_profile}",
      "give one of --robot"),
    # ---- sample self-collision
    C("sample-n-zero", "option", "sample self-collision --n 0 --out " + NEW,
      "--n must be a positive", absent=NEW),
    C("sample-n-negative", "option", "sample self-collision --n -5 --out " + NEW,
      "--n must be a positive", absent=NEW),
    C("sample-n-huge", "disk", "sample self-collision --n 1000000000000 --out " + NEW,
      "needs about|TB|--force", absent=NEW),
    C("sample-seed-negative", "option", "sample self-collision --n 100 --seed -1 --out " + NEW,
      "--seed must be >= 0", absent=NEW),
    C("sample-strategy", "option", "sample self-collision --n 10 --strategy sideways --out "
      + NEW, "unknown strategy|sideways", absent=NEW),
    C("sample-geometry", "option", "sample self-collision --n 10 --geometry blob --out " + NEW,
      "--geometry|blob", absent=NEW),
    C("sample-shard-size", "option", "sample self-collision --n 10 --shard-size 0 --out " + NEW,
      "--shard-size", absent=NEW),
    C("sample-collided-fraction", "option", "sample self-collision --n 10 --strategy boundary "
      "--collided-fraction 1.5 --out " + NEW, "--collided-fraction|1.5", absent=NEW),
    C("sample-near-band", "option", "sample self-collision --n 10 --near-low 0.1 --near-high "
      "0.01 --out " + NEW, "--near-low < --near-high", absent=NEW),
    C("sample-near-fraction", "option", "sample self-collision --n 10 --near-fraction 2 --out "
      + NEW, "--near-fraction|2", absent=NEW),
    C("sample-workers-zero", "usage", "sample self-collision --n 10 --workers 0 --out " + NEW,
      "--workers", absent=NEW),
    C("sample-unknown-option", "usage", "sample self-collision --n 10 --frobnicate --out " + NEW,
      "No such option|--frobnicate", absent=NEW),
    C("sample-not-an-int", "usage", "sample self-collision --n ten --out " + NEW,
      "--n|valid integer", absent=NEW),
    C("sample-out-is-file", "file", "sample self-collision --n 100 --shard-size 100 --out "
      "{afile}", "not a directory"),
    C("sample-out-nonempty", "overwrite", "sample self-collision --n 100 --shard-size 100 --out "
      "{notds}", "not empty"),
    C("sample-out-other-config", "overwrite", "sample self-collision --n 300 --seed 9 "
      "--shard-size 150 --out {nod}", "different configuration"),
    C("sample-out-other-robot", "overwrite", "sample self-collision --robot ur5 --n 300 "
      "--seed 3 --shard-size 150 --out {nod}", "different configuration"),
    C("sample-unknown-robot", "file", "sample self-collision --robot r2d2 --n 10 --out " + NEW,
      "unknown robot"),
    C("sample-missing-urdf", "file", "sample self-collision --n 10 --urdf {base}/none.urdf "
      "--out " + NEW, "URDF file not found"),
    C("sample-missing-srdf", "file", "sample self-collision --n 10 --srdf {base}/none.srdf "
      "--out " + NEW, "SRDF file not found"),
    C("sample-inverted-limits", "robot", "sample self-collision --n 10 --urdf {inv_urdf} "
      "--out " + NEW, "inverted", absent=NEW),
    C("sample-nan-limits", "robot", "sample self-collision --n 10 --urdf {nan_urdf} --out "
      + NEW, "non-finite", absent=NEW),
    C("sample-no-movable", "robot", "sample self-collision --n 10 --urdf {fixed_urdf} --out "
      + NEW, "no movable joints", absent=NEW),
    # ---- sample jsdf (the non-watertight mesh is found inside the worker processes)
    C("jsdf-configs-zero", "option", "sample jsdf --configs 0 --out " + NEW, "--configs",
      absent=NEW),
    C("jsdf-points-zero", "option", "sample jsdf --configs 2 --points-per-config 0 --out " + NEW,
      "--points-per-config", absent=NEW),
    C("jsdf-seed-negative", "option", "sample jsdf --configs 2 --seed -2 --out " + NEW,
      "--seed must be >= 0", absent=NEW),
    C("jsdf-joint-margin", "option", "sample jsdf --configs 2 --joint-margin -1 --out " + NEW,
      "--joint-margin must be >= 0", absent=NEW),
    C("jsdf-huge", "disk", "sample jsdf --configs 100000000 --points-per-config 100000 --out "
      + NEW, "needs about|--force", absent=NEW),
    C("jsdf-unknown-robot", "file", "sample jsdf --robot r2d2 --configs 2 --out " + NEW,
      "unknown robot|r2d2", absent=NEW),
    # ---- dataset
    C("dataset-missing", "file", "dataset info {base}/none", "not found"),
    C("dataset-not-a-dataset", "file", "dataset info {notds}", "no manifest.json"),
    C("dataset-bad-json", "manifest", "dataset info {badjson}", "not valid JSON"),
    C("dataset-corrupted-shard", "manifest", "dataset info {corrupt}", "fails its checksum"),
    C("dataset-tampered-counts", "manifest", "dataset info {tamp}", "counts do not match"),
    C("dataset-tampered-rows", "manifest", "dataset info {tamprows}", "301 rows"),
    C("dataset-jsdf-tampered-histogram", "manifest", "dataset info {jsdftamp}",
      "counts do not match|distance_histogram_per_link.l1"),
    C("dataset-incomplete", "manifest", "dataset info {incomplete}", "incomplete|re-run"),
    C("dataset-other-robot", "file", "dataset info {nod} --robot ur5", "made for robot"),
    # ---- train sca
    C("train-lr-nan", "option", "train sca --data {sc} --out " + NEW + ".npz --lr nan",
      "--lr must be a finite", absent=NEW + ".npz"),
    C("train-lr-zero", "option", "train sca --data {sc} --out " + NEW + ".npz --lr 0",
      "--lr must be", absent=NEW + ".npz"),
    C("train-lr-inf", "option", "train sca --data {sc} --out " + NEW + ".npz --lr inf",
      "--lr must be", absent=NEW + ".npz"),
    C("train-seed-negative", "option", "train sca --data {sc} --out " + NEW + ".npz --seed -1",
      "--seed must be >= 0", absent=NEW + ".npz"),
    C("train-max-rows-zero", "option", "train sca --data {sc} --out " + NEW + ".npz "
      "--max-rows 0", "--max-rows must be > 0", absent=NEW + ".npz"),
    C("train-minutes-nan", "option", "train sca --data {sc} --out " + NEW + ".npz --minutes nan",
      "--minutes", absent=NEW + ".npz"),
    C("train-device-bogus", "option", "train sca --data {sc} --out " + NEW + ".npz --device tpu",
      "--device must be", absent=NEW + ".npz"),
    C("train-arch", "option", "train sca --data {sc} --out " + NEW + ".npz --arch 16,x",
      "--arch", absent=NEW + ".npz"),
    C("train-form", "option", "train sca --data {sc} --out " + NEW + ".npz --form fuzzy",
      "--form|fuzzy", absent=NEW + ".npz"),
    C("train-out-existing", "overwrite", "train sca --data {sc} --out {existing_model} "
      "--epochs 1", "already exists|--force"),
    C("train-out-is-dir", "overwrite", "train sca --data {sc} --out {full} --epochs 1",
      "is a directory"),
    C("train-out-under-file", "os", "train sca --data {sc} --out {afile}/m.npz --epochs 1",
      "cannot write into"),
    C("train-data-missing", "file", "train sca --data {base}/none --out " + NEW + ".npz",
      "not found", absent=NEW + ".npz"),
    C("train-data-corrupt", "manifest", "train sca --data {corrupt} --out " + NEW + ".npz",
      "fails its checksum", absent=NEW + ".npz"),
    C("train-all-collided", "degenerate", "train sca --data {allcol} --out " + NEW + ".npz",
      "all 100 rows are collided|SRDF", absent=NEW + ".npz"),
    C("train-all-free", "degenerate", "train sca --data {allfree} --out " + NEW + ".npz",
      "all 100 rows are free|--strategy boundary", absent=NEW + ".npz"),
    C("sample-boundary-nothing-collides", "degenerate", "sample self-collision --urdf {ok_urdf} "
      "--srdf {empty_srdf} --strategy boundary --n 100 --shard-size 100 --workers 1 --out "
      + NEW, "not one collided configuration|--strategy uniform"),
    C("train-distance-form-no-distances", "option", "train sca --data {nod} --form distance "
      "--out " + NEW + ".npz", "without distances", absent=NEW + ".npz"),
    C("train-uniform-without-near", "testset", "train sca --data {sc} --out " + NEW + ".npz "
      "--uniform-test {uni}", "--uniform-test needs --near-test", absent=NEW + ".npz"),
    C("train-near-without-uniform", "testset", "train sca --data {sc} --out " + NEW + ".npz "
      "--near-test {uni}", "--near-test needs --uniform-test", absent=NEW + ".npz"),
    C("train-uniform-missing-path", "testset", "train sca --data {sc} --out " + NEW + ".npz "
      "--uniform-test {base}/none --near-test {sc}", "--uniform-test|not found",
      absent=NEW + ".npz"),
    C("train-test-other-robot", "testset", "train sca --data {sc} --out " + NEW + ".npz "
      "--uniform-test {ur5ds} --near-test {sc}", "--uniform-test|made for robot",
      absent=NEW + ".npz"),
    C("train-near-test-no-distances", "testset", "train sca --data {sc} --out " + NEW + ".npz "
      "--uniform-test {uni} --near-test {nod}", "--near-test|no distances",
      absent=NEW + ".npz"),
    C("train-corrupt-checkpoint", "file", "train sca --data {sc} --out {ck_out} --epochs 1",
      "checkpoint|corrupted|m.npz.ckpt.npz", absent="{ck_out}"),
    C("train-jsdf-on-sc-data", "testset", "train jsdf --data {sc} --out " + NEW + ".npz",
      "self_collision dataset|jsdf", absent=NEW + ".npz"),
    C("train-sca-on-jsdf-data", "testset", "train sca --data {jsdf} --out " + NEW + ".npz",
      "jsdf dataset|self_collision", absent=NEW + ".npz"),
    C("train-jsdf-test-wrong-kind", "testset", "train jsdf --data {jsdf} --test {sc} --out "
      + NEW + ".npz", "--test|self_collision dataset|must be jsdf", absent=NEW + ".npz"),
    C("train-jsdf-out-existing", "overwrite", "train jsdf --data {sc} --out {existing_model}",
      "already exists"),
    C("train-jsdf-lr-negative", "option", "train jsdf --data {sc} --out " + NEW + ".npz "
      "--lr -1", "--lr must be", absent=NEW + ".npz"),
    # ---- evaluate
    C("evaluate-missing-model", "file", "evaluate {base}/none.npz --data {sc}",
      "model file not found"),
    C("evaluate-garbage-model", "file", "evaluate {existing_model} --data {sc}",
      "not a readable model file|existing.npz"),
    C("evaluate-missing-data", "file", "evaluate {models}/panda_sca.npz --data {base}/none",
      "not found"),
    C("evaluate-other-robot", "file", "evaluate {models}/panda_sca.npz --data {ur5ds}",
      "made for robot"),
    C("evaluate-near-band-nan", "option", "evaluate {models}/panda_sca.npz --data {sc} "
      "--near-band nan", "--near-band"),
    C("evaluate-dataset-is-file", "file", "evaluate {models}/panda_sca.npz --data {afile}",
      "is a file"),
    C("evaluate-jsdf-other-robot", "file", "evaluate {models}/panda_jsdf.npz --data {jsdf}",
      "made for robot"),
    C("evaluate-jsdf-on-sc", "file", "evaluate {models}/panda_jsdf.npz --data {sc}",
      "JSDF models need jsdf data"),
    # ---- simulate / report
    C("simulate-unknown-scenario", "option", "simulate --scenario moonwalk --out " + NEW,
      "moonwalk", absent=NEW),
    C("simulate-out-nonempty", "overwrite", "simulate --scenario sca-jl --out {full} "
      "--model-dir {models}", "not empty|--force"),
    C("simulate-duration-zero", "option", "simulate --scenario sca-jl --duration 0 --out " + NEW,
      "--duration must be > 0"),
    C("simulate-max-speed", "option", "simulate --scenario sca-jl --max-speed -1 --out " + NEW,
      "--max-speed"),
    C("simulate-missing-models", "file", "simulate --scenario sca-jl --duration 0.01 "
      "--sca-model {base}/none_sca.npz --out " + NEW + " --no-plots",
      "none_sca.npz|not found|--sca-model", absent=NEW),
    C("simulate-model-dir-missing", "file", "simulate --scenario sca-jl --duration 0.01 "
      "--model-dir {base}/none --out " + NEW + " --no-plots",
      "--model-dir|not found|bundled models", absent=NEW),
    C("report-out-nonempty", "overwrite", "report --out {full} --quick", "not empty|--force"),
    C("report-out-is-file", "overwrite", "report --out {afile} --quick", "not a directory"),
    # ---- bench
    C("bench-sampling-n-too-small", "usage", "bench sampling --n 10", "--n"),
    C("bench-sampling-unknown-robot", "file", "bench sampling --n 100 --n-naive 10 "
      "--robot r2d2", "unknown robot"),
    C("bench-evaluator-missing-model", "file", "bench evaluator --sca {base}/none.npz",
      "model file not found"),
    C("bench-evaluator-swapped-models", "file", "bench evaluator --sca {models}/panda_jsdf.npz "
      "--jsdf {models}/panda_sca.npz", "is a jsdf model"),
    C("bench-controller-missing-model", "file", "bench controller --sca-model {base}/none.npz",
      "does not exist"),
    C("bench-controller-unknown-solver", "option", "bench controller --solver bogus "
      "--iterations 10", "--solver|bogus"),
    C("bench-controller-unknown-cvxpy-solver", "option", "bench controller --cvxpy-solver NOPE "
      "--iterations 10", "--cvxpy-solver|NOPE"),
    C("bench-jsdf-workers-zero", "usage", "bench jsdf --workers 0", "--workers"),
    # ---- demo
    C("demo-n-too-small", "option", "demo --n 10 --out " + NEW, "--n must be >= 1000",
      absent=NEW),
    C("demo-missing-model-dir", "file", "demo --model-dir {base}/none --out " + NEW,
      "--model-dir|not found", absent=NEW),
    C("demo-out-is-file", "os", "demo --out {afile} --skip-simulation --n 1000",
      "not a directory"),
    # ---- root
    C("root-unknown-command", "usage", "frobnicate", "No such command"),
    C("root-unknown-option", "usage", "--frobnicate", "No such option"),
]

# ---- issue 21: the cases a new user found, damaged files of every kind, every command's options
NPZ = NEW + ".npz"
INIT = "{base}/init_{id}"  # robot init outputs: neither INIT.toml nor INIT.srdf may be left
INIT_BOTH = INIT + ".toml;" + INIT + ".srdf"
CASES += [
    # simulate / report / campaign options
    C("simulate-duration-inf", "option", "simulate --scenario sca-jl --duration inf --out " + NEW,
      "--duration must be > 0|finite", absent=NEW),
    C("simulate-duration-nan", "option", "simulate --scenario sca-jl --duration nan --out " + NEW,
      "--duration must be > 0|finite", absent=NEW),
    C("simulate-duration-huge", "option", "simulate --scenario sca-jl --duration 1e300 --out "
      + NEW, "--duration|at most 3600", absent=NEW),
    C("simulate-plant-bogus", "option", "simulate --scenario sca-jl --plant bullet --out " + NEW,
      "--plant|bullet", absent=NEW),
    C("simulate-sca-form-bogus", "option", "simulate --scenario sca-jl --sca-form fuzzy --out "
      + NEW, "--sca-form|fuzzy", absent=NEW),
    C("simulate-sca-form-mismatch", "file", "simulate --scenario sca-jl --duration 0.01 "
      "--sca-form distance --sca-model {models}/panda_sca_paper_arch.npz --no-plots --out " + NEW,
      "classification-form|--sca-form classification", absent=NEW),
    C("simulate-sca-model-is-jsdf", "file", "simulate --scenario sca-jl --duration 0.01 "
      "--sca-model {models}/panda_jsdf.npz --no-plots --out " + NEW, "holds a 'jsdf' model",
      absent=NEW),
    C("simulate-jsdf-model-is-sca", "file", "simulate --scenario eca-jl --duration 0.01 "
      "--jsdf-model {models}/panda_sca.npz --no-plots --out " + NEW, "holds a 'sca' model",
      absent=NEW),
    C("simulate-sca-model-truncated", "file", "simulate --scenario sca-jl --duration 0.01 "
      "--sca-model {trunc_sca} --no-plots --out " + NEW, "trunc_sca.npz", absent=NEW),
    C("simulate-sca-model-flipped-byte", "file", "simulate --scenario sca-jl --duration 0.01 "
      "--sca-model {flip_sca} --no-plots --out " + NEW, "flip_sca.npz", absent=NEW),
    C("simulate-profile-urdf-dir", "file", "simulate --scenario sca-jl --profile "
      "{urdfdir_profile} --out " + NEW, "is a directory", absent=NEW),
    C("report-plant-bogus", "option", "report --quick --plant bullet --out " + NEW,
      "--plant|bullet", absent=NEW),
    C("report-campaign-episodes-negative", "option", "report --quick --campaign-episodes -1 "
      "--out " + NEW, "--campaign-episodes must be >= 0", absent=NEW),
    C("report-campaign-folder-not-a-campaign", "overwrite", "report --quick --force "
      "--campaign-episodes 1 --out {rep_notcamp}", "not a campaign",
      absent="{rep_notcamp}/sca-jl"),
    C("campaign-episodes-zero", "option", "campaign --episodes 0 --out " + NEW,
      "--episodes must be >= 1", absent=NEW),
    C("campaign-seed-negative", "option", "campaign --episodes 1 --seed -1 --out " + NEW,
      "--seed must be >= 0", absent=NEW),
    C("campaign-duration-nan", "option", "campaign --episodes 1 --duration nan --out " + NEW,
      "--duration", absent=NEW),
    C("campaign-duration-huge", "option", "campaign --episodes 1 --duration 1e300 --out " + NEW,
      "--duration|at most 3600", absent=NEW),
    C("campaign-workers-zero", "option", "campaign --episodes 1 --workers 0 --out " + NEW,
      "--workers must be >= 1", absent=NEW),
    C("campaign-plant-bogus", "option", "campaign --episodes 1 --duration 3 --plant bullet "
      "--out " + NEW, "unknown plant|bullet", absent=NEW),
    C("campaign-robot-conflict", "option", "campaign --episodes 1 --robot panda --profile "
      "{ur5_profile} --out " + NEW, "give one of --robot", absent=NEW),
    C("campaign-no-models-for-urdf", "file", "campaign --episodes 1 --duration 3 --urdf "
      "{ok_urdf} --srdf {empty_srdf} --out " + NEW, "model file|not found", absent=NEW),
    C("campaign-sca-model-is-jsdf", "file", "campaign --episodes 1 --duration 3 --sca-model "
      "{models}/panda_jsdf.npz --out " + NEW, "holds a 'jsdf' model", absent=NEW),
    C("campaign-sca-model-garbage", "file", "campaign --episodes 1 --duration 3 --sca-model "
      "{existing_model} --out " + NEW, "not a readable model file", absent=NEW),
    C("campaign-out-is-file", "overwrite", "campaign --episodes 1 --duration 3 --out {afile}",
      "is a file"),
    C("campaign-json-truncated-unrecoverable", "overwrite", "campaign --episodes 1 --duration 3 "
      "--out {camp_trunc}", "campaign.json is damaged|do not record|--force"),
    C("campaign-json-other-config", "overwrite", "campaign --episodes 1 --duration 3 --out "
      "{camp_other}", "another configuration|--force"),
    C("campaign-episodes-other-config", "overwrite", "campaign --episodes 1 --duration 3 --out "
      "{camp_eps_other}", "campaign.json is missing|another configuration|seed"),
    C("campaign-not-a-campaign-force", "overwrite", "campaign --episodes 1 --duration 3 --force "
      "--out {notds}", "not a campaign"),
    # robot init: validated before anything is written
    Case("robot-init-name-slash-space", "option", ["robot", "init", "--urdf", "{ok_urdf}",
         "--name", "my/ur5 arm", "--out", INIT + ".toml"], "--name 'my/ur5 arm'|'/'|letters",
         absent=INIT_BOTH),
    Case("robot-init-name-empty", "option", ["robot", "init", "--urdf", "{ok_urdf}", "--name",
         "", "--out", INIT + ".toml"], "--name ''|empty", absent=INIT_BOTH),
    C("robot-init-ee-base", "option", "robot init --urdf {ok_urdf} --end-effector base --out "
      + INIT + ".toml", "--end-effector 'base'|not moved by any joint", absent=INIT_BOTH),
    C("robot-init-lock-outside-limits", "option", "robot init --urdf {ok_urdf} --lock j1=9.0 "
      "--out " + INIT + ".toml", "j1=9|outside the joint's limits", absent=INIT_BOTH),
    C("robot-init-lock-fixed-joint", "option", "robot init --urdf {ur5_urdf} --lock "
      "ee_fixed_joint=0 --out " + INIT + ".toml", "ee_fixed_joint|'fixed'|not a movable",
      absent=INIT_BOTH),
    C("robot-init-lock-twice", "option", "robot init --urdf {ok_urdf} --lock j1=0.1 --lock "
      "j1=0.2 --out " + INIT + ".toml", "'j1' is given twice", absent=INIT_BOTH),
    C("robot-init-lock-unknown", "option", "robot init --urdf {ok_urdf} --lock elbow=0 --out "
      + INIT + ".toml", "'elbow' is not a joint|j1", absent=INIT_BOTH),
    C("robot-init-lock-not-number", "option", "robot init --urdf {ok_urdf} --lock j1=zero "
      "--out " + INIT + ".toml", "--lock must be JOINT=VALUE", absent=INIT_BOTH),
    C("robot-init-lock-every-joint", "robot", "robot init --urdf {ok_urdf} --lock j1=0 --lock "
      "j2=0 --out " + INIT + ".toml", "no movable joints", absent=INIT_BOTH),
    C("robot-init-urdf-dir", "file", "robot init --urdf {base}/robots --out " + INIT + ".toml",
      "is a directory", absent=INIT_BOTH),
    C("robot-init-out-not-toml", "option", "robot init --urdf {ok_urdf} --out " + INIT + ".yaml",
      "--out must name a .toml", absent=INIT + ".yaml;" + INIT + ".srdf"),
    # robot profiles with one bad entry
    C("robot-info-profile-lock-string", "file", "robot info --profile {lockstr_profile}",
      "locked_joints.wrist_3_joint|finite number"),
    C("robot-info-profile-lock-bool", "file", "robot info --profile {lockbool_profile}",
      "locked_joints.wrist_3_joint|finite number"),
    C("robot-info-profile-home-string", "file", "robot info --profile {homestr_profile}",
      "home must be a list of numbers"),
    C("robot-info-profile-home-length", "file", "robot info --profile {homelen_profile}",
      "home has 2 values|6 joints"),
    C("robot-info-profile-urdf-dir", "file", "robot info --profile {urdfdir_profile}",
      "is a directory"),
    C("robot-info-profile-srdf-dir", "file", "robot info --profile {srdfdir_profile}",
      "is a directory"),
    C("robot-info-profile-campaign-string", "file", "robot info --profile {campstr_profile}",
      "campaign.sa_floor|finite number"),
    C("robot-info-profile-model-path", "file", "robot info --profile {modelpath_profile}",
      "models.sca must be a file name"),
    C("robot-info-profile-negative-limit", "file", "robot info --profile {badlimit_profile}",
      "limits.velocity must be > 0"),
    C("robot-info-profile-unknown-key", "file", "robot info --profile {unknownkey_profile}",
      "unknown key|colour"),
    C("robot-info-profile-no-name", "file", "robot info --profile {noname_profile}",
      "'name'|required"),
    C("robot-info-profile-binary", "file", "robot info --profile {binary_profile}",
      "binary.toml|not valid TOML"),
    C("robot-info-profile-is-dir", "file", "robot info --profile {base}/robots",
      "is a directory"),
    C("robot-info-urdf-dir", "file", "robot info --urdf {base}/robots", "is a directory"),
    C("robot-info-srdf-dir", "file", "robot info --robot ur5 --srdf {base}/robots",
      "is a directory"),
    C("robot-pairs-urdf-dir", "file", "robot pairs --urdf {base}/robots --out {base}/p.srdf",
      "is a directory", absent="{base}/p.srdf"),
    # Ray: fail fast on an address where nothing listens (never hang, never run locally)
    C("sample-ray-unreachable", "option", "sample self-collision --n 10 --backend ray "
      "--ray-address 127.0.0.1:1 --out " + NEW, "could not reach|127.0.0.1:1", absent=NEW),
    C("sample-ray-address-malformed", "option", "sample self-collision --n 10 --backend ray "
      "--ray-address nowhere --out " + NEW, "--ray-address 'nowhere'|HOST:PORT", absent=NEW),
    C("sample-ray-address-without-ray", "option", "sample self-collision --n 10 --ray-address "
      "127.0.0.1:1 --out " + NEW, "needs --backend ray", absent=NEW),
    C("certify-ray-unreachable", "option", "certify {models}/panda_sca.npz --backend ray "
      "--ray-address 127.0.0.1:1 --n 10", "could not reach|127.0.0.1:1"),
    # certify
    C("certify-level-huge", "option", "certify {models}/panda_sca.npz --level 1e30 --n 10",
      "--level 1e+30|far outside"),
    C("certify-level-nan", "option", "certify {models}/panda_sca.npz --level nan --n 10",
      "--level must be a finite"),
    C("certify-n-zero", "option", "certify {models}/panda_sca.npz --n 0", "--n must be"),
    C("certify-n-search-zero", "option", "certify {models}/panda_sca.npz --n 10 --n-search 0",
      "--n-search must be positive"),
    C("certify-n-uniform-negative", "option", "certify {models}/panda_sca.npz --n 10 "
      "--n-uniform -1", "--n-uniform"),
    C("certify-workers-zero", "option", "certify {models}/panda_sca.npz --n 10 --workers 0",
      "--workers must be >= 1"),
    C("certify-backend-bogus", "option", "certify {models}/panda_sca.npz --n 10 --backend dask",
      "--backend|dask"),
    C("certify-write-fewer-points", "overwrite", "certify {cert_sca} --write --n 3000",
      "100000|3000|--force"),
    C("certify-write-no-search", "overwrite", "certify {cert_sca} --write --n 100000 "
      "--no-search", "--no-search|--force"),
    C("certify-out-existing", "overwrite", "certify {models}/panda_sca.npz --n 10 --out "
      "{existing_model}", "already exists|--force"),
    C("certify-truncated-model", "file", "certify {trunc_sca} --n 10", "trunc_sca.npz"),
    C("certify-flipped-byte-model", "file", "certify {flip_sca} --n 10", "flip_sca.npz"),
    C("certify-empty-model", "file", "certify {empty} --n 10", "empty.npz"),
    C("certify-npy-as-model", "file", "certify {array_npy} --n 10", "array.npy"),
    # refine
    C("refine-visited-truncated", "file", "refine --model {models}/panda_sca.npz --data {sc} "
      "--out " + NPZ + " --visited {trunc_log}", "--visited|trunc_log.npz|not a readable",
      absent=NPZ),
    C("refine-visited-no-q", "file", "refine --model {models}/panda_sca.npz --data {sc} --out "
      + NPZ + " --visited {noq_log}", "no 'q' array", absent=NPZ),
    C("refine-visited-wrong-width", "file", "refine --model {models}/panda_sca.npz --data {sc} "
      "--out " + NPZ + " --visited {badq_log}", "(T, 7)", absent=NPZ),
    C("refine-visited-missing", "file", "refine --model {models}/panda_sca.npz --data {sc} "
      "--out " + NPZ + " --visited {base}/none.npz", "visited log not found", absent=NPZ),
    C("refine-visited-npy", "file", "refine --model {models}/panda_sca.npz --data {sc} --out "
      + NPZ + " --visited {array_npy}", "not a readable", absent=NPZ),
    C("refine-rounds-zero", "option", "refine --model {models}/panda_sca.npz --data {sc} --out "
      + NPZ + " --rounds 0", "--rounds must be", absent=NPZ),
    C("refine-levels-bad", "option", "refine --model {models}/panda_sca.npz --data {sc} --out "
      + NPZ + " --levels a,b", "--levels", absent=NPZ),
    C("refine-model-missing", "file", "refine --model {base}/none.npz --data {sc} --out " + NPZ,
      "model file not found", absent=NPZ),
    C("refine-data-missing", "file", "refine --model {models}/panda_sca.npz --data {base}/none "
      "--out " + NPZ, "dataset directory not found", absent=NPZ),
    C("refine-jsdf-model", "file", "refine --model {models}/panda_jsdf.npz --data {sc} --out "
      + NPZ, "refine needs", absent=NPZ),
    C("refine-truncated-model", "file", "refine --model {trunc_sca} --data {sc} --out " + NPZ,
      "trunc_sca.npz", absent=NPZ),
    C("refine-out-is-model", "option", "refine --model {cert_sca} --data {sc} --out {cert_sca}",
      "--out must differ"),
    # damaged model files and datasets read by evaluate / train / dataset
    C("evaluate-truncated-model", "file", "evaluate {trunc_sca} --data {sc}", "trunc_sca.npz"),
    C("evaluate-flipped-byte-model", "file", "evaluate {flip_sca} --data {sc}", "flip_sca.npz"),
    C("evaluate-empty-model", "file", "evaluate {empty} --data {sc}", "empty.npz"),
    C("evaluate-npz-not-a-model", "file", "evaluate {notmodel} --data {sc}", "notmodel.npz"),
    C("evaluate-truncated-shard", "manifest", "evaluate {models}/panda_sca.npz --data "
      "{trunc_shard}", "shard-00000.npy"),
    C("dataset-truncated-shard", "manifest", "dataset info {trunc_shard}", "shard-00000.npy"),
    C("dataset-missing-shard", "manifest", "dataset info {missing_shard}", "shard-00001.npy"),
    C("dataset-manifest-is-list", "manifest", "dataset info {manifest_list}",
      "manifest.json|not a JSON object"),
    C("dataset-manifest-kind-edited", "manifest", "dataset info {manifest_kind}", "teleport"),
    C("dataset-manifest-shards-edited", "manifest", "dataset info {manifest_noshards}",
      "manifest.json|shards"),
    C("train-truncated-shard", "manifest", "train sca --data {trunc_shard} --out " + NPZ,
      "shard-00000.npy", absent=NPZ),
    C("train-manifest-is-list", "manifest", "train sca --data {manifest_list} --out " + NPZ,
      "manifest.json|not a JSON object", absent=NPZ),
    # bench
    C("bench-controller-sca-model-is-jsdf", "file", "bench controller --sca-model "
      "{models}/panda_jsdf.npz --iterations 10", "jsdf"),
    C("bench-controller-sca-model-truncated", "file", "bench controller --sca-model "
      "{trunc_sca} --iterations 10", "trunc_sca.npz"),
    C("bench-evaluator-truncated", "file", "bench evaluator --sca {trunc_sca}", "trunc_sca.npz"),
    C("bench-sampling-ray-unreachable", "option", "bench sampling --n 1000 --n-naive 10 "
      "--backend ray --ray-address 127.0.0.1:1", "could not reach|127.0.0.1:1"),
    C("bench-controller-iterations-zero", "usage", "bench controller --iterations 0",
      "--iterations"),
    # more options of every command (a demanding user's tries)
    C("certify-seed-negative", "option", "certify {models}/panda_sca.npz --n 10 --seed -1",
      "--seed must be >= 0"),
    C("certify-svm-model", "file", "certify {models}/panda_sca_svm.npz --n 10",
      "SCA_SVM|certify needs"),
    C("refine-lr-nan", "option", "refine --model {models}/panda_sca.npz --data {sc} --out "
      + NPZ + " --lr nan", "learning rate (finite)", absent=NPZ),
    C("refine-minutes-nan", "option", "refine --model {models}/panda_sca.npz --data {sc} --out "
      + NPZ + " --minutes-per-round nan", "--minutes-per-round must be a finite", absent=NPZ),
    C("refine-uniform-test-missing", "testset", "refine --model {models}/panda_sca.npz --data "
      "{sc} --out " + NPZ + " --uniform-test {base}/none --near-test {sc}",
      "--uniform-test|not found", absent=NPZ),
    C("refine-uniform-test-jsdf", "testset", "refine --model {models}/panda_sca.npz --data {sc} "
      "--out " + NPZ + " --uniform-test {jsdf} --near-test {sc}", "--uniform-test|jsdf dataset",
      absent=NPZ),
    C("refine-per-round-zero", "option", "refine --model {models}/panda_sca.npz --data {sc} "
      "--out " + NPZ + " --per-round 0", "--per-round must be at least 10", absent=NPZ),
    C("refine-exploit-two", "option", "refine --model {models}/panda_sca.npz --data {sc} --out "
      + NPZ + " --exploit 2", "fractions must be in [0, 1)", absent=NPZ),
    C("refine-level-shares-mismatch", "option", "refine --model {models}/panda_sca.npz --data "
      "{sc} --out " + NPZ + " --level-shares 1,1", "one per level fraction", absent=NPZ),
    C("refine-device-bogus", "option", "refine --model {models}/panda_sca.npz --data {sc} "
      "--out " + NPZ + " --device tpu", "--device must be", absent=NPZ),
    C("refine-overestimate-classification", "option", "refine --model {models}/panda_sca.npz "
      "--data {sc} --out " + NPZ + " --overestimate-weight 2", "distance-form models only",
      absent=NPZ),
    C("refine-data-jsdf", "testset", "refine --model {models}/panda_sca.npz --data {jsdf} "
      "--out " + NPZ, "jsdf dataset|self_collision", absent=NPZ),
    C("train-epochs-zero", "usage", "train sca --data {sc} --out " + NPZ + " --epochs 0",
      "--epochs", absent=NPZ),
    C("train-minutes-negative", "option", "train sca --data {sc} --out " + NPZ + " --minutes -1",
      "--minutes must be a finite", absent=NPZ),
    C("train-jsdf-form-bogus", "option", "train jsdf --data {jsdf} --urdf {ok_urdf} --srdf "
      "{empty_srdf} --out " + NPZ + " --form blob", "--form must be structured", absent=NPZ),
    C("evaluate-near-band-negative", "option", "evaluate {models}/panda_sca.npz --data {sc} "
      "--near-band -1", "--near-band must be"),
    C("jsdf-configs-per-shard-zero", "option", "sample jsdf --configs 2 --configs-per-shard 0 "
      "--out " + NEW, "--configs-per-shard must be positive", absent=NEW),
    C("sample-near-low-negative", "option", "sample self-collision --n 10 --near-low -1 --out "
      + NEW, "--near-low", absent=NEW),
    C("demo-n-negative", "option", "demo --n -1 --out " + NEW, "--n must be >= 1000",
      absent=NEW),
    C("simulate-max-speed-nan", "option", "simulate --scenario sca-jl --max-speed nan --out "
      + NEW, "--max-speed", absent=NEW),
    C("simulate-model-of-other-robot", "file", "simulate --scenario all --robot ur5 --sca-model "
      "{models}/panda_sca.npz --duration 0.01 --no-plots --out " + NEW,
      "trained for robot 'panda'", absent=NEW),
    C("campaign-model-of-other-robot", "file", "campaign --episodes 1 --duration 3 --robot ur5 "
      "--sca-model {models}/panda_sca.npz --out " + NEW, "trained for robot 'panda'",
      absent=NEW),
    C("report-model-of-other-robot", "file", "report --quick --robot ur5 --sca-model "
      "{models}/panda_sca.npz --out " + NEW, "trained for robot 'panda'", absent=NEW),
    C("dataset-other-pair-set", "file", "dataset info {nod} --robot panda --srdf {empty_srdf}",
      "another set of checked link pairs"),
    C("robot-init-seed-negative", "option", "robot init --urdf {ok_urdf} --seed -1 --out "
      + INIT + ".toml", "--seed must be >= 0", absent=INIT_BOTH),
    C("robot-init-srdf-other-robot", "robot", "robot init --urdf {ok_urdf} --srdf {ur5_srdf} "
      "--out " + INIT + ".toml", "names links the URDF does not have", absent=INIT_BOTH),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_table(case: Case, env: dict[str, Any]) -> None:
    fill = {**env, "id": case.id}
    args = [a.format(**fill) for a in case.args]
    if case.setup:
        case.setup(fill)
    before = sha_tree(env["base"], *USED_MODELS)
    t0 = time.perf_counter()
    r = run(*args)
    took = time.perf_counter() - t0
    assert_one_line_error(r, case.code, case.needle)
    after = sha_tree(env["base"], *USED_MODELS)
    for path, digest in before.items():
        assert after.get(path) == digest, f"{path} changed or vanished"
    for gone in (case.absent or "").split(";"):
        assert not gone or not Path(gone.format(**fill)).exists(), f"{gone} was left behind"
    assert took < 30, f"{case.id} took {took:.1f} s to refuse"


def test_table_covers_every_group_and_category() -> None:
    groups = {c.args[0] for c in CASES}
    assert {"robot", "sample", "dataset", "train", "evaluate", "simulate", "report", "bench",
            "demo", "certify", "refine"} <= groups
    cats = {c.category for c in CASES}
    assert {"option", "file", "robot", "disk", "os", "overwrite", "manifest", "testset",
            "degenerate", "usage"} <= cats
    # Every stage that takes the robot options refuses a conflicting pair of them.
    conflicts = {c.args[0] for c in CASES if c.needle.startswith("give one of --robot")}
    assert {"robot", "sample", "dataset", "train", "certify", "bench"} <= conflicts
    assert len(CASES) >= 60


def test_issue21_rows_cover_every_command_and_damaged_file_kind() -> None:
    """Issue 21: >= 190 rows; every command group; every kind of damaged file the toolkit
    reads (model .npz truncated / flipped byte / empty / not a model, dataset shard and
    manifest, profile TOML, log.npz, campaign and report folders)."""
    assert len(CASES) >= 190
    assert len({c.id for c in CASES}) == len(CASES)
    groups = {c.args[0] for c in CASES}
    assert {"robot", "sample", "dataset", "train", "evaluate", "simulate", "report", "campaign",
            "bench", "demo", "certify", "refine"} <= groups
    ids = " ".join(c.id for c in CASES)
    for kind in ("truncated-model", "flipped-byte", "empty-model", "not-a-model",
                 "truncated-shard", "missing-shard", "manifest", "profile", "visited-truncated",
                 "campaign-json-truncated", "campaign-folder"):
        assert kind in ids, kind


def test_certify_no_search_says_not_searched(env: dict[str, Any]) -> None:
    """--no-search does not claim "ε*: not found" (nothing was searched); a level whose sampled
    level set has no colliding point is reported as such."""
    r = run("certify", str(MODELS / "panda_sca.npz"), "--no-search", "--level", "14",
            "--n", "60", "--n-uniform", "0", "--n-near", "0")
    assert r.exit_code == 0, r.output
    out = " ".join(r.stdout.split())
    assert "not found" not in out
    assert "ε*: not searched (--no-search)" in out
    assert "Γ = 14 has 0 colliding of 60 points (none collides" in out
    r = run("certify", str(MODELS / "panda_sca.npz"), "--no-search", "--level", "14",
            "--n", "60", "--n-uniform", "0", "--n-near", "0", "--json")
    d = json.loads(r.stdout)
    assert d["margin"] is None and d["margin_searched"] is False


def test_check_locked_joints_api(env: dict[str, Any]) -> None:
    """The check robot init (and profile loading) use: joint of the URDF that moves, given
    once, a finite value inside its limits."""
    from boundary_learn.errors import ConfigError
    from boundary_learn.robot.profile import check_locked_joints

    ur5 = env["ur5_urdf"]
    assert check_locked_joints(ur5, {}) == {}
    assert check_locked_joints(ur5, {"wrist_3_joint": 0.5}) == {"wrist_3_joint": 0.5}
    assert check_locked_joints(ur5, [("elbow_joint", 3.14159)]) == {"elbow_joint": 3.14159}
    for bad, needle in (([("elbow_joint", 9.0)], "outside the joint's limits"),
                        ([("elbow_joint", 0.0), ("elbow_joint", 0.1)], "given twice"),
                        ({"ee_fixed_joint": 0.0}, "'fixed'"),
                        ({"nope": 0.0}, "not a joint"),
                        ({"elbow_joint": "zero"}, "finite number"),
                        ({"elbow_joint": float("nan")}, "finite number"),
                        ({"elbow_joint": True}, "finite number")):
        with pytest.raises(ConfigError, match=needle):
            check_locked_joints(ur5, bad)


@pytest.mark.parametrize("workers", ["1", "2"])
def test_jsdf_open_mesh_repaired_or_hull_with_one_warning(env: dict[str, Any], workers: str,
                                                           tmp_path: Path) -> None:
    """A mesh with holes is repaired on load (no warning); one that stays open (non-manifold)
    gets its convex hull for the signed distance, with one warning naming the link and file —
    in the parent, however many workers; ``--unsigned`` keeps the mesh and warns nothing."""
    common = ["--srdf", env["empty_srdf"], "--configs", "4", "--points-per-config", "10",
              "--configs-per-shard", "2", "--workers", workers]
    hull = "convex hull"
    r = run("sample", "jsdf", "--urdf", env["open_urdf"], *common, "--out", str(tmp_path / "o"))
    assert r.exit_code == 0, r.output
    assert hull not in r.stderr
    # Its own copy (the hull warning is given once per process and mesh file).
    fin = tmp_path / "robot" / "fin.urdf"
    shutil.copytree(rob_dir(env["base"]), fin.parent)
    r = run("sample", "jsdf", "--urdf", str(fin), *common, "--out", str(tmp_path / "f"))
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if hull in ln]
    assert len(lines) == 1 and lines[0].startswith("warning:"), r.stderr
    assert "link l1" in lines[0] and "fin.stl" in lines[0] and "--unsigned" in lines[0]
    assert not [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    r = run("sample", "jsdf", "--urdf", str(fin), *common, "--unsigned", "--out",
            str(tmp_path / "u"))
    assert r.exit_code == 0, r.output
    assert hull not in r.stderr and "unsigned distances" in r.stdout
    man = json.loads((tmp_path / "u" / "manifest.json").read_text())
    assert man["config"]["sampler"]["unsigned"] is True
    assert "unsigned" not in json.loads((tmp_path / "f" / "manifest.json").read_text())[
        "config"]["sampler"]


def test_device_cuda_without_cuda(env: dict[str, Any]) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    out = env["base"] / "cuda.npz"
    r = run("train", "sca", "--data", env["sc"], "--out", str(out), "--device", "cuda")
    assert_one_line_error(r, 2, "CUDA is not available|--device cpu")
    assert not out.exists()


@pytest.mark.parametrize(("err", "needle"), [
    (PermissionError(errno.EACCES, "Permission denied", "/x/shard-00000.npy"),
     "permission denied|/x/shard-00000.npy"),
    (OSError(errno.ENOSPC, "No space left on device", "/x/m.npz"), "no space left|/x/m.npz"),
    (OSError(errno.EROFS, "Read-only file system", "/ro/m.npz"), "read-only|/ro/m.npz"),
    (FileNotFoundError(errno.ENOENT, "No such file or directory", "/x/y"), "not found|/x/y"),
    (IsADirectoryError(errno.EISDIR, "Is a directory", "/x"), "is a directory"),
    (MemoryError(), "out of memory"),
])
def test_os_errors_are_one_line_user_errors(err: BaseException, needle: str) -> None:
    from boundary_learn_cli._common import classify

    code, line = classify(err)
    assert code == 2 and line.startswith("error:") and "\n" not in line
    for w in needle.split("|"):
        assert w in line.lower() or w in line


def test_permission_error_mid_run_is_one_line(env: dict[str, Any], monkeypatch) -> None:
    from boundary_learn.dataset import store

    def denied(path: Path, data: bytes) -> None:
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    out = env["base"] / "denied"
    monkeypatch.setattr(store, "_atomic_write_bytes", denied)
    r = run("sample", "self-collision", "--n", "100", "--shard-size", "100", "--out", str(out))
    assert_one_line_error(r, 2, "permission denied|manifest.json")


# ------------------------------------------------------------------ warnings, not errors
def test_workers_above_cores_warn_and_cap(env: dict[str, Any]) -> None:
    out = env["base"] / "capped"
    r = run("sample", "self-collision", "--n", "100", "--shard-size", "100", "--workers",
            "1000", "--out", str(out))
    assert r.exit_code == 0, r.output
    assert "warning: --workers 1000 is more than the" in r.stderr
    assert (out / "manifest.json").is_file()


def test_ur5_always_touching_pair_reported_and_disabled(env: dict[str, Any]) -> None:
    r = run("robot", "info", "--robot", "ur5", "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert "ee_link wrist_3_link" in info["auto_disabled_pairs"]
    assert ["ee_link", "wrist_3_link"] not in info["allowed_pairs"]
    assert info["always_colliding_allowed_pairs"] == {}
    from boundary_learn.dataset import load_dataset

    ds = load_dataset(env["ur5ds"])
    assert 0.0 < ds.collided.mean() < 0.5  # was 1.0 before the sanity check


# ------------------------------------------------------------------ manifests and resumes
def test_failed_start_does_not_block_the_corrected_command(env: dict[str, Any]) -> None:
    """A manifest with no shards (a run that died before its first shard) gives way."""
    from boundary_learn.dataset.store import DatasetWriter

    out = env["base"] / "restart"
    DatasetWriter(out, kind="self_collision", robot={"name": "x"}, config={"seed": -1},
                  fields=[{"name": "q", "dtype": "<f8", "shape": [7], "unit": "rad"}],
                  n_shards=3)
    r = run("sample", "self-collision", "--n", "100", "--shard-size", "100", "--out", str(out))
    assert r.exit_code == 0, r.output
    assert json.loads((out / "manifest.json").read_text())["complete"] is True


def test_disk_full_is_one_line_and_resumable(env: dict[str, Any], monkeypatch) -> None:
    from boundary_learn.dataset import load_dataset, store

    real = store._atomic_write_bytes
    calls = {"n": 0}

    def full_after_one_shard(path: Path, data: bytes) -> None:
        if path.name.startswith("shard-"):
            calls["n"] += 1
            if calls["n"] > 1:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data)

    monkeypatch.setattr(store, "_atomic_write_bytes", full_after_one_shard)
    out = env["base"] / "diskfull"
    args = ("sample", "self-collision", "--n", "300", "--shard-size", "100", "--workers", "1",
            "--out", str(out))
    r = run(*args)
    assert_one_line_error(r, 2, "no space left|shard-00001.npy")
    kept = sha_tree(out / "shard-00000.npy")
    monkeypatch.setattr(store, "_atomic_write_bytes", real)
    r = run(*args)
    assert r.exit_code == 0 and "resumed: 100 rows" in r.output, r.output
    assert sha_tree(out / "shard-00000.npy") == kept
    assert len(load_dataset(out)) == 300


def test_internal_error_hint_and_debug(env: dict[str, Any], monkeypatch) -> None:
    import boundary_learn_cli.commands.dataset as cmd

    def boom(*_a: Any, **_k: Any) -> None:
        raise RuntimeError("boom")

    monkeypatch.setattr(cmd, "load_dataset", boom)
    r = run("dataset", "info", env["nod"])
    assert r.exit_code == 1 and "Traceback" not in r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("internal error: RuntimeError: boom")
    assert "--debug" in lines[0] and "report" in lines[0]
    r = run("--debug", "dataset", "info", env["nod"])
    assert isinstance(r.exception, RuntimeError)  # the traceback is the caller's to show
    r = run("dataset", "info", env["nod"], env={"BOUNDARY_LEARN_DEBUG": "1"})
    assert isinstance(r.exception, RuntimeError)
    # User errors stay one line under --debug.
    r = run("--debug", "robot", "info", "--robot", "r2d2")
    assert_one_line_error(r, 2, "unknown robot")


def test_force_replaces_a_model_atomically(env: dict[str, Any]) -> None:
    out = env["base"] / "forced.npz"
    out.write_bytes(b"old")
    r = run("train", "sca", "--data", env["sc"], "--out", str(out), "--arch", "4",
            "--epochs", "1", "--device", "cpu", "--force")
    assert r.exit_code == 0, r.output
    from boundary_learn.export import load_model

    assert load_model(out).kind == "sca"
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".tmp")]


def test_atomic_model_write_keeps_the_old_file_on_failure(tmp_path: Path, monkeypatch) -> None:
    from boundary_learn.export import modelfile

    p = tmp_path / "m.npz"
    modelfile.write_model_file(p, {"w": np.ones(3)}, {"kind": "x"})
    before = sha_tree(p)

    def fail(*_a: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(modelfile.os, "replace", fail)
    with pytest.raises(OSError):
        modelfile.write_model_file(p, {"w": np.zeros(3)}, {"kind": "x"})
    assert sha_tree(p) == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.npz"]
    monkeypatch.undo()
    with pytest.raises(modelfile.OutputExistsError):
        modelfile.write_model_file(p, {"w": np.zeros(3)}, {"kind": "x"}, overwrite=False)
    assert sha_tree(p) == before


def test_verify_counts_api(env: dict[str, Any]) -> None:
    from boundary_learn.dataset import load_dataset
    from boundary_learn.dataset.store import verify_counts
    from boundary_learn.errors import DatasetCorruptedError

    verify_counts(load_dataset(env["nod"]))
    with pytest.raises(DatasetCorruptedError, match="collided"):
        verify_counts(load_dataset(env["tamp"]))


# ------------------------------------------------------------------ evaluator joint limits
def test_check_limits_modes() -> None:
    from boundary_learn.errors import JointLimitError
    from boundary_learn.export import load_model
    from boundary_learn.export.evaluators import OutsideJointLimitsWarning

    inside = np.zeros(7)
    inside[3] = -1.5
    m = load_model(MODELS / "panda_sca.npz")
    outside = m.upper + 0.3
    assert m.check_limits == "warn"
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        m.value(inside)
        assert not w
        m.value(outside)
        m.evaluate(np.stack([outside, inside]))
        m.evaluate_directional(outside, np.zeros(7))
    assert [x.category for x in w] == [OutsideJointLimitsWarning]  # once per model
    assert "panda_joint" in str(w[0].message) and "outside the joint range" in str(w[0].message)
    strict = load_model(MODELS / "panda_sca.npz", check_limits="raise")
    with pytest.raises(JointLimitError, match="outside the joint range"):
        strict.evaluate_directional(outside, np.zeros(7))
    with pytest.raises(JointLimitError):
        strict.value(np.stack([inside, outside]))
    strict.evaluate_directional(inside, np.zeros(7))
    strict.evaluate_directional(outside, np.zeros(7), checked=False)  # trusted fast path
    assert list(strict.outside_limits(np.stack([inside, outside]))) == [False, True]
    with pytest.raises(JointLimitError):
        m.check_q_limits(outside, mode="raise")  # explicit check for the fast-path callers
    m.check_q_limits(inside, mode="raise")
    quiet = load_model(MODELS / "panda_sca.npz", check_limits="ignore")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        quiet.value(outside)
    with pytest.raises(ValueError, match="check_limits"):
        load_model(MODELS / "panda_sca.npz", check_limits="maybe")


def test_jsdf_check_limits_allows_its_training_margin() -> None:
    from boundary_learn.errors import JointLimitError
    from boundary_learn.export import load_model

    m = load_model(MODELS / "panda_jsdf_compact.npz", check_limits="raise")
    span = m.upper - m.lower
    m.value(m.upper + 0.04 * span, np.zeros(3))  # inside the 5 % the data covered
    with pytest.raises(JointLimitError):
        m.value(m.upper + 0.2 * span, np.zeros(3))
    with pytest.raises(JointLimitError):  # the control-loop method checks too
        m.evaluate_directional(m.upper + 0.2 * span, np.zeros(7), np.zeros(3))
    m.evaluate_directional(m.upper + 0.2 * span, np.zeros(7), np.zeros((1, 3)), checked=False)


# ------------------------------------------------------------------ worker processes
def _kill_self(_ctx: Any, _index: int) -> dict[str, np.ndarray]:
    os.kill(os.getpid(), signal.SIGKILL)
    return {}


def _init_none() -> None:
    return None


def test_dead_worker_is_one_clear_error() -> None:
    from boundary_learn.errors import WorkerError
    from boundary_learn.sampling.parallel import run_shards
    from boundary_learn_cli._common import classify

    with pytest.raises(WorkerError) as ei:
        list(run_shards(_kill_self, [0, 1], init=_init_none, init_args=(), workers=2))
    code, line = classify(ei.value)
    assert code == 2 and "worker process died" in line and "\n" not in line


def test_workers_die_with_their_parent(tmp_path: Path) -> None:
    """``kill -9`` of the sampler leaves no worker behind (PR_SET_PDEATHSIG)."""
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "big"
    cmd = [sys.executable, "-m", "boundary_learn", "sample", "self-collision", "--n", "2000000",
           "--shard-size", "2000", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        parent = psutil.Process(proc.pid)
        kids: list[Any] = []
        deadline = time.time() + 60
        while time.time() < deadline and len(kids) < 2:
            kids = parent.children(recursive=True)
            time.sleep(0.2)
        assert len(kids) >= 2, "workers did not start"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        _gone, alive = psutil.wait_procs(kids, timeout=15)
        for p in alive:  # do not leave them behind when the test fails
            p.kill()
        assert not alive, f"orphaned workers: {[p.pid for p in alive]}"
    finally:
        if proc.poll() is None:
            proc.kill()
    # What was written is intact (the next run would resume from it).
    from boundary_learn.dataset import load_dataset

    load_dataset(out, allow_incomplete=True)

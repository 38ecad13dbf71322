"""The Ray backend of sampling (issue 14): same bytes as the local pool, resume, one-line errors.

Ray runs locally with 2 CPUs, started once for the module (the CLI subprocess tests start their
own private Ray as the command does by default). Everything is tiny: a few shards of a few
hundred rows.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.errors import ConfigError, WorkerError
from boundary_learn.robot import RobotModel
from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
from boundary_learn.sampling.backends import RAY_INSTALL_HINT, map_shards, validate_backend
from boundary_learn.sampling.jsdf import JsdfSamplerConfig, sample_jsdf
from boundary_learn_cli._common import classify
from boundary_learn_cli.main import app

ray = pytest.importorskip(
    "ray", reason="the Ray extra is not installed (pip install boundary-learn[ray])"
)

runner = CliRunner()
IDENTITY = ("schema_version", "kind", "robot", "config", "fields", "n_shards", "shards",
            "counts", "complete", "link_names")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local 2-CPU Ray for the module (map_shards uses it as it is and leaves it running)."""
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING,
                 runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
    # The job functions below live in this test module, which Ray's workers cannot import.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    if started:
        ray.shutdown()


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.from_preset("panda")


def run_cli(*args: str):
    return runner.invoke(app, list(args), env={"COLUMNS": "200"})


def fingerprint(path: Path) -> dict[str, Any]:
    """sha256 of every shard file + the manifest's identity fields (no timestamps)."""
    m = json.loads((path / "manifest.json").read_text())
    shards = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
              for p in sorted(path.glob("shard-*.npy"))}
    return {"shards_sha256": shards, "manifest": {k: m.get(k) for k in IDENTITY}}


def assert_one_line_error(r, needle: str) -> None:
    assert "Traceback" not in r.output, r.output
    assert r.exit_code == 2, (r.exit_code, r.output)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and all(ln.startswith(("error:", "warning:")) for ln in lines), lines
    for word in needle.split("|"):
        assert word.lower() in errors[0].lower(), (word, errors[0])


# ----------------------------------------------------------------------------- same bytes
def test_self_collision_boundary_same_bytes_as_local(panda, tmp_path: Path) -> None:
    cfg = SelfCollisionSamplerConfig(n=900, strategy="boundary", shard_size=300, seed=11)
    s_loc = sample_self_collision(panda, cfg, tmp_path / "local", workers=2)
    s_ray = sample_self_collision(panda, cfg, tmp_path / "ray", workers=2, backend="ray")
    assert s_ray["backend"] == "ray" and s_loc["backend"] == "local"
    a, b = fingerprint(tmp_path / "local"), fingerprint(tmp_path / "ray")
    assert len(a["shards_sha256"]) == 3 and a["manifest"]["complete"]
    assert a == b
    assert s_ray["collided"] == s_loc["collided"] > 0


def test_self_collision_uniform_with_distances_same_bytes(panda, tmp_path: Path) -> None:
    cfg = SelfCollisionSamplerConfig(n=500, shard_size=200, seed=5, distances=True)
    sample_self_collision(panda, cfg, tmp_path / "one", workers=1)
    sample_self_collision(panda, cfg, tmp_path / "ray", workers=2, backend="ray")
    a, b = fingerprint(tmp_path / "one"), fingerprint(tmp_path / "ray")
    assert len(a["shards_sha256"]) == 3  # the last shard is short (100 rows)
    assert a == b


def test_jsdf_same_bytes_as_local(panda, tmp_path: Path) -> None:
    cfg = JsdfSamplerConfig(configs=4, points_per_config=40, configs_per_shard=2, seed=3)
    sample_jsdf(panda, cfg, tmp_path / "local", workers=2)
    s = sample_jsdf(panda, cfg, tmp_path / "ray", workers=2, backend="ray")
    assert s["rows"] == 160
    assert fingerprint(tmp_path / "local") == fingerprint(tmp_path / "ray")


@pytest.mark.parametrize("cmd", [
    ["self-collision", "--n", "400", "--shard-size", "200", "--distances"],
    ["jsdf", "--configs", "4", "--points-per-config", "20", "--configs-per-shard", "2"],
])
def test_cli_backend_ray_same_dataset_as_local(tmp_path: Path, cmd: list[str]) -> None:
    outs = {}
    for backend in ("local", "ray"):
        outs[backend] = tmp_path / backend
        r = run_cli("sample", *cmd, "--seed", "4", "--workers", "2", "--backend", backend,
                    "--out", str(outs[backend]))
        assert r.exit_code == 0, r.output
        assert ("backend ray:" in r.stdout) == (backend == "ray")
        assert "generated" in r.stdout
    assert fingerprint(outs["local"]) == fingerprint(outs["ray"])
    # Complete: a rerun with either backend has nothing to do.
    r = run_cli("sample", *cmd, "--seed", "4", "--backend", "ray", "--out", str(outs["local"]))
    assert r.exit_code == 0 and "already complete" in r.stdout, r.output


# ----------------------------------------------------------------------------- resume
class _Stop(Exception):
    pass


def _interrupted(panda, cfg, out: Path, backend: str, after: int) -> None:
    """Sample until ``after`` shards are written, then stop (as a Ctrl-C would)."""
    seen: list[int] = []

    def on_shard(done: int, _total: int) -> None:
        seen.append(done)
        if len(seen) > after:  # the first call reports what was there before
            raise _Stop

    with pytest.raises(_Stop):
        sample_self_collision(panda, cfg, out, workers=2, on_shard=on_shard, backend=backend)
    m = json.loads((out / "manifest.json").read_text())
    assert len(m["shards"]) == after and not m["complete"]


@pytest.mark.parametrize(("first", "then"), [("local", "ray"), ("ray", "local")])
def test_either_backend_resumes_the_other(panda, tmp_path: Path, first: str, then: str) -> None:
    cfg = SelfCollisionSamplerConfig(n=1000, shard_size=200, seed=7)
    sample_self_collision(panda, cfg, tmp_path / "whole", workers=2)
    _interrupted(panda, cfg, tmp_path / "part", first, after=2)
    s = sample_self_collision(panda, cfg, tmp_path / "part", workers=2, backend=then)
    assert s["new_rows"] == 600 and s["resumed_rows"] == 400
    assert fingerprint(tmp_path / "part") == fingerprint(tmp_path / "whole")


@pytest.mark.slow
def test_killed_driver_resumes_identically(panda, tmp_path: Path) -> None:
    """``kill -9`` of the CLI driver mid-run (own local Ray); the same command finishes the set,
    byte-identical to an uninterrupted run; the killed run's Ray processes do not linger."""
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "killed"
    args = ["sample", "self-collision", "--n", "60000", "--shard-size", "1000", "--seed", "9",
            "--workers", "2", "--backend", "ray", "--out", str(out)]
    cmd = [sys.executable, "-m", "boundary_learn", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    kids: list[Any] = []
    try:
        deadline = time.time() + 180
        done = 0
        while time.time() < deadline and proc.poll() is None:
            kids = psutil.Process(proc.pid).children(recursive=True) or kids
            mp = out / "manifest.json"
            try:
                done = len(json.loads(mp.read_text())["shards"]) if mp.is_file() else 0
            except (json.JSONDecodeError, OSError):  # pragma: no cover - replaced atomically
                done = 0
            if done >= 1:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert done >= 1, "no shard written before the deadline"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    m = json.loads((out / "manifest.json").read_text())
    assert 1 <= len(m["shards"]) < m["n_shards"] and not m["complete"]
    # The workers stop at once with their raylet; Ray's own agents exit about a minute later
    # (after failing to flush their logs to the dead GCS) — checked after the rerun.
    _gone, busy = psutil.wait_procs(kids, timeout=30)
    assert all("Agent" in p.name() for p in busy if p.is_running()), busy
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "resumed" in r.stdout
    cfg = SelfCollisionSamplerConfig(n=60000, shard_size=1000, seed=9)
    sample_self_collision(panda, cfg, tmp_path / "whole", workers=2)
    assert fingerprint(out) == fingerprint(tmp_path / "whole")
    _gone, alive = psutil.wait_procs(busy, timeout=120)
    for p in alive:  # do not leave them behind when the test fails
        p.kill()
    assert not alive, f"Ray processes of the killed driver still alive: {alive}"


# ----------------------------------------------------------------------------- errors
def _raise_config_error(_ctx: Any, index: int) -> dict[str, np.ndarray]:
    if index == 1:
        raise ConfigError(f"shard {index} refuses")
    return {"x": np.zeros(1)}


def _init_none() -> None:
    return None


def _init_fails() -> None:
    raise ConfigError("context could not be built")


def _kill_self(_ctx: Any, _index: int) -> dict[str, np.ndarray]:
    os.kill(os.getpid(), signal.SIGKILL)
    return {}


def test_job_error_reaches_the_caller_as_itself() -> None:
    with pytest.raises(ConfigError) as ei:
        list(map_shards(_raise_config_error, [0, 1, 2], init=_init_none, workers=2,
                        backend="ray"))
    assert type(ei.value) is ConfigError and str(ei.value) == "shard 1 refuses"
    assert classify(ei.value) == (2, "error: shard 1 refuses")
    with pytest.raises(ConfigError, match=r"^context could not be built$"):
        list(map_shards(_raise_config_error, [0, 1], init=_init_fails, workers=2,
                        backend="ray"))


def test_dead_ray_worker_is_one_clear_error() -> None:
    with pytest.raises(WorkerError) as ei:
        list(map_shards(_kill_self, [0], init=_init_none, workers=2, backend="ray"))
    code, line = classify(ei.value)
    assert code == 2 and "ray worker died" in line.lower() and "\n" not in line


def test_job_module_missing_on_the_workers_is_one_line(tmp_path: Path, monkeypatch) -> None:
    """A job whose module only the driver can import (as on a cluster node without the package)."""
    (tmp_path / "only_on_the_driver.py").write_text(
        "def init():\n    return 1\n\ndef job(ctx, i):\n    return i\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import only_on_the_driver as mod

    with pytest.raises(ConfigError) as ei:
        list(map_shards(mod.job, [0, 1], init=mod.init, workers=2, backend="ray"))
    code, line = classify(ei.value)
    assert code == 2 and "\n" not in line
    assert "only_on_the_driver" in line and "same boundary_learn installation" in line


def test_worker_with_other_robot_files_is_refused(panda) -> None:
    """A node whose URDF differs from the driver's (another package version) labels nothing."""
    from boundary_learn.errors import RobotMismatchError
    from boundary_learn.sampling.self_collision import _init_context, generate_shard

    cfg = SelfCollisionSamplerConfig(n=100, shard_size=50)
    good = panda.identity()
    res = dict(map_shards(generate_shard, [0, 1], init=_init_context,
                          init_args=(panda.spec, cfg, good), workers=2, backend="ray"))
    assert sorted(res) == [0, 1]
    bad = {**good, "urdf_sha256": "0" * 64}
    with pytest.raises(RobotMismatchError, match="same boundary_learn installation"):
        list(map_shards(generate_shard, [0, 1], init=_init_context,
                        init_args=(panda.spec, cfg, bad), workers=2, backend="ray"))


def test_failing_worker_task_is_the_one_line_cli_error(tmp_path: Path) -> None:
    """A mesh with no signed distance found inside the Ray tasks: the same line as the local
    backend. (A box with a face missing is repaired on load now, and an unrepairable open mesh
    is replaced by its convex hull; a flat one has neither.)"""
    import trimesh

    trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]],
                    [[0, 1, 2], [0, 2, 3]]).export(tmp_path / "open.stl")
    (tmp_path / "empty.srdf").write_text('<robot name="tiny"/>')
    (tmp_path / "open.urdf").write_text("""<?xml version="1.0"?>
<robot name="tiny">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.05"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <link name="l1"><collision><origin xyz="0 0 0.1"/><geometry><mesh filename="open.stl"/>
  </geometry></collision></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <link name="l2"><collision><origin xyz="0 0 0.1"/><geometry><box size="0.04 0.04 0.2"/>
  </geometry></collision></link>
</robot>""")
    lines = {}
    for backend in ("local", "ray"):
        r = run_cli("sample", "jsdf", "--urdf", str(tmp_path / "open.urdf"), "--srdf",
                    str(tmp_path / "empty.srdf"), "--configs", "4", "--points-per-config", "10",
                    "--configs-per-shard", "2", "--workers", "2", "--backend", backend,
                    "--out", str(tmp_path / f"out-{backend}"))
        assert_one_line_error(r, "not watertight|open.stl|l1")
        lines[backend] = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert lines["ray"] == lines["local"]


def test_missing_ray_is_one_line_naming_the_extra(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    out = tmp_path / "ds"
    for cmd in (["sample", "self-collision", "--n", "100"],
                ["sample", "jsdf", "--configs", "2"]):
        r = run_cli(*cmd, "--backend", "ray", "--out", str(out))
        assert_one_line_error(r, RAY_INSTALL_HINT)
        assert not out.exists()
    r = run_cli("bench", "sampling", "--backend", "ray", "--json")
    assert_one_line_error(r, RAY_INSTALL_HINT)
    # The local backend does not need Ray.
    r = run_cli("sample", "self-collision", "--n", "100", "--shard-size", "100", "--workers",
                "1", "--out", str(out))
    assert r.exit_code == 0, r.output


def test_backend_option_validation(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    r = run_cli("sample", "self-collision", "--n", "100", "--backend", "dask", "--out", str(out))
    assert_one_line_error(r, "--backend|local or ray|dask")
    r = run_cli("sample", "jsdf", "--configs", "2", "--ray-address", "auto", "--out", str(out))
    assert_one_line_error(r, "--ray-address|--backend ray")
    r = run_cli("bench", "sampling", "--backend", "spark")
    assert_one_line_error(r, "--backend")
    assert not out.exists()
    with pytest.raises(ConfigError, match="--backend must be local or ray"):
        validate_backend("threads")
    with pytest.raises(ConfigError, match="--backend must be local or ray"):
        map_shards(_raise_config_error, [0], init=_init_none, backend="threads")


# ----------------------------------------------------------------------------- bench
def test_bench_sampling_ray_json() -> None:
    r = run_cli("bench", "sampling", "--backend", "ray", "--backends-only", "--backend-n", "3000",
                "--shard-size", "500", "--repeats", "1", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)["backends"]
    assert d["identical"] is True and d["workers"] == 2 and d["ray_cpus"] == 2
    assert set(d["configs_per_second"]) == {"local", "ray"}
    assert all(v > 0 for v in d["configs_per_second"].values())
    want = d["configs_per_second"]["local"] / d["configs_per_second"]["ray"] - 1
    assert d["ray_overhead_fraction"] == pytest.approx(want)
    assert d["meets_target"] == (d["ray_overhead_fraction"] <= 0.15)
    assert d["ray_startup_seconds"] == 0.0  # this module's Ray was already running
    r = run_cli("bench", "sampling", "--backends-only")
    assert_one_line_error(r, "--backends-only|--backend ray")


# ------------------------------------------------------------------ certification labelling
def test_certify_labels_on_ray_equal_local(panda: RobotModel) -> None:
    """Issue 14: the labelling of certification runs on Ray with the same labels."""
    from boundary_learn.certify import ExactLabeler

    q = panda.sample_uniform(np.random.default_rng(3), 900)
    local = ExactLabeler(panda, workers=1, chunk=200)(q)
    remote_lab = ExactLabeler(panda, workers=2, chunk=200, backend="ray")
    remote = remote_lab(q)
    remote_lab.close()
    assert ray.is_initialized()  # the module's Ray was reused, not shut down
    np.testing.assert_array_equal(remote.collided, local.collided)
    np.testing.assert_array_equal(remote.distance, local.distance)
    assert local.collided.any() and not local.collided.all()


def test_certify_cli_backend_ray_same_result(tmp_path: Path) -> None:
    model = Path(__file__).resolve().parents[1] / "models" / "panda_sca_paper_arch.npz"
    args = ["certify", str(model), "--n", "300", "--n-search", "300", "--n-uniform", "5000",
            "--n-near", "0", "--seed", "5", "--json"]
    a = run_cli(*args)
    b = run_cli(*args, "--backend", "ray", "--workers", "2")
    assert a.exit_code == 0 and b.exit_code == 0, (a.output, b.output)
    da, db = json.loads(a.stdout), json.loads(b.stdout)
    assert db["config"]["labelling_backend"] == "ray"
    def timeless(d: Any) -> Any:
        if isinstance(d, dict):
            return {k: timeless(v) for k, v in d.items() if k != "seconds"}
        if isinstance(d, list):
            return [timeless(v) for v in d]
        return d

    for key in ("margin", "level_set", "accuracy", "search"):
        assert timeless(da[key]) == timeless(db[key]), key
    bad = run_cli("certify", str(model), "--ray-address", "auto")
    assert_one_line_error(bad, "needs --backend ray")

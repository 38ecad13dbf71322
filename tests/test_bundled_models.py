"""The shipped models travel with the package (``boundary_learn.models``) and every command that
reads defaults finds them from any working directory, without writing into the installed copy.

The wheel itself (built, installed into a fresh venv, run from a temporary folder) is the slow
test in ``test_wheel.py``.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn import load_model
from boundary_learn import models as bundled
from boundary_learn.robot.profile import RobotProfile
from boundary_learn_cli.main import app

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args), env={"COLUMNS": "150"})


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_every_shipped_model_is_bundled_and_loads_by_name():
    shipped = sorted(p.stem for p in (REPO / "models").glob("*.npz"))
    assert shipped and bundled.available() == shipped
    for name in shipped:
        p = bundled.path(name)
        assert p.is_file() and _sha(p) == _sha(REPO / "models" / f"{name}.npz")
        assert bundled.path(f"{name}.npz") == p
        m = load_model(name, check_limits="ignore")
        assert m.meta["robot"]["name"] in ("panda", "ur5")


def test_load_model_takes_a_bundled_name_beside_a_path():
    by_name = load_model("panda_sca")
    by_path = load_model(REPO / "models" / "panda_sca.npz")
    q = np.random.default_rng(0).uniform(by_path.lower, by_path.upper)
    assert by_name.value(q) == by_path.value(q)
    assert by_name.margin == by_path.margin
    svm = load_model("panda_sca_svm")  # every bundled kind opens, the SVM form included
    assert svm.kind == "sca_svm" and np.isfinite(svm.value(q))


def test_names_that_are_not_bundled(tmp_path, monkeypatch):
    with pytest.raises(bundled.BundledModelNotFoundError, match="panda_sca, "):
        bundled.path("no_such_model")
    assert not bundled.is_bundled_name("models/panda_sca.npz")  # a path, not a name
    assert not bundled.is_bundled_name("")
    # a file of that name in the working directory is a path, not the bundled model
    monkeypatch.chdir(tmp_path)
    (tmp_path / "panda_sca.npz").write_bytes(b"")
    assert not bundled.is_bundled_name("panda_sca.npz")
    assert bundled.is_bundled_name("panda_sca")


def test_resolution_order_model_dir_then_bundled(tmp_path):
    prof = RobotProfile.bundled("panda")
    assert prof.find_model("sca") == prof.model_path("sca") == bundled.path("panda_sca")
    # a folder that lacks the file: the bundled one is found; model_path stays the folder's
    # place (a destination must never resolve into the bundled models)
    assert prof.find_model("sca", tmp_path) == bundled.path("panda_sca")
    assert prof.model_path("sca", tmp_path) == tmp_path / "panda_sca.npz"
    # a folder that holds it: that one
    shutil.copyfile(bundled.path("panda_sca"), tmp_path / "panda_sca.npz")
    assert prof.find_model("sca", tmp_path) == tmp_path / "panda_sca.npz"
    # neither holds it: the folder's candidate, so a "not found" error names a real place
    assert bundled.resolve("nothing.npz", tmp_path) == tmp_path / "nothing.npz"


def test_checkout_models_are_not_treated_as_an_installed_bundle():
    # the editable checkout's models/ is the project's source of the models
    assert not bundled.is_installed_bundle(bundled.path("panda_sca"))


@pytest.fixture
def installed_bundle(tmp_path, monkeypatch):
    """A bundled-model folder laid out as in site-packages (no pyproject.toml beside it)."""
    d = tmp_path / "site-packages" / "boundary_learn" / "_model_files"
    d.mkdir(parents=True)
    for p in (REPO / "models").glob("*.npz"):
        shutil.copyfile(p, d / p.name)
    monkeypatch.setattr(bundled, "bundled_dir", lambda: d)
    return d


def test_installed_bundle_is_protected(installed_bundle):
    assert bundled.is_installed_bundle(installed_bundle / "panda_sca.npz")
    assert bundled.path("panda_sca") == installed_bundle / "panda_sca.npz"


def test_certify_never_writes_into_an_installed_bundle(installed_bundle, tmp_path):
    p = installed_bundle / "panda_sca.npz"
    before = _sha(p)
    r = run("certify", "panda_sca", "--write", "--n", "50", "--no-search", "--n-uniform", "0",
            "--n-near", "0")
    assert r.exit_code == 2 and "--out FILE" in r.output and "Traceback" not in r.output
    r = run("certify", "panda_sca", "--out", str(installed_bundle / "x.npz"), "--n", "50")
    assert r.exit_code == 2 and "inside the installed package" in r.output
    assert _sha(p) == before


def test_certify_out_writes_a_certified_copy(tmp_path):
    src = bundled.path("panda_sca_paper_arch")
    before = _sha(src)
    out = tmp_path / "certified.npz"
    args = ("certify", "panda_sca_paper_arch", "--n", "200", "--no-search", "--n-uniform", "0",
            "--n-near", "0", "--level", "5", "--out", str(out))
    r = run(*args)
    assert r.exit_code == 0, r.output
    assert _sha(src) == before  # the bundled model is left as it is
    cert = load_model(out).meta["certification"]
    assert cert["level_set"]["n"] > 0 and cert["level_set"]["level"] == pytest.approx(5.0)
    r = run(*args)  # never over an existing file without --force
    assert r.exit_code == 2 and "already exists" in r.output
    r = run("certify", str(src), "--write", "--out", str(tmp_path / "y.npz"))
    assert r.exit_code == 2 and "not both" in r.output


def test_commands_find_the_bundled_models_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no models/ here
    out = tmp_path / "sim"
    r = run("simulate", "--scenario", "sca-jl", "--duration", "0.05", "--out", str(out),
            "--no-plots")
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert Path(m["model_files"]["sca"]) == bundled.path("panda_sca")
    assert m["model_dir"] is None
    r = run("robot", "info", "--robot", "ur5", "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.output)["profile"]
    assert Path(info["bundled_models"]["sca"]) == bundled.path("ur5_sca")
    r = run("simulate", "--scenario", "sca-jl", "--duration", "0.05", "--out",
            str(tmp_path / "sim2"), "--sca-model", "panda_sca_wide", "--no-plots")
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "sim2" / "metrics.json").read_text())
    assert Path(m["model_files"]["sca"]) == bundled.path("panda_sca_wide")
    assert not any(tmp_path.glob("models*"))


def test_model_dir_searched_first_and_checked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run("simulate", "--scenario", "sca-jl", "--out", str(tmp_path / "s"), "--model-dir",
            str(tmp_path / "typo"))
    assert r.exit_code == 2 and "--model-dir" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "s").exists()  # refused before anything was written
    mine = tmp_path / "mine"
    mine.mkdir()
    shutil.copyfile(bundled.path("panda_sca_wide"), mine / "panda_sca.npz")
    r = run("simulate", "--scenario", "sca-jl", "--duration", "0.05", "--out",
            str(tmp_path / "s"), "--model-dir", str(mine), "--no-plots")
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "s" / "metrics.json").read_text())
    assert Path(m["model_files"]["sca"]) == mine / "panda_sca.npz"
    assert m["model_dir"] == str(mine)


def test_bench_controller_refuses_a_model_that_does_not_load(tmp_path):
    bad = tmp_path / "hostname"
    bad.write_text("not a model\n")
    r = run("bench", "controller", "--sca-model", str(bad), "--iterations", "10",
            "--cvxpy-iterations", "1", "--cvxpy-rebuild-iterations", "1", "--no-variants")
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    r = run("bench", "controller", "--sca-model", "panda_jsdf_compact", "--iterations", "10",
            "--cvxpy-iterations", "1", "--cvxpy-rebuild-iterations", "1", "--no-variants")
    assert r.exit_code == 2 and "expected a 'sca'" in r.output, r.output

"""The typer CLI, through CliRunner: happy paths and every user error (one line, exit != 0)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from boundary_learn_cli.main import app

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args), env={"COLUMNS": "150"})


def _assert_user_error(r, needle: str) -> None:
    assert r.exit_code != 0
    assert needle in r.output
    assert "Traceback" not in r.output


def test_version():
    r = run("--version")
    assert r.exit_code == 0 and "boundary-learn 0.1.0" in r.output


def test_python_m_entry_point():
    r = subprocess.run([sys.executable, "-m", "boundary_learn", "--version"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "0.1.0" in r.stdout


def test_robot_info_text_and_json():
    r = run("robot", "info", "--robot", "panda")
    assert r.exit_code == 0, r.output
    assert "panda_joint7" in r.output and "20 allowed" in r.output
    r = run("robot", "info", "--robot", "panda", "--json")
    info = json.loads(r.output)
    assert info["joint_names"][3] == "panda_joint4" and len(info["allowed_pairs"]) == 20


def test_robot_pairs_writes_srdf(tmp_path):
    out = tmp_path / "ur5.srdf"
    r = run("robot", "pairs", "--robot", "ur5", "--out", str(out), "--samples", "500")
    assert r.exit_code == 0, r.output
    assert "disable_collisions" in out.read_text() and "Adjacent" in out.read_text()
    r = run("robot", "pairs", "--robot", "ur5", "--out", str(out))
    _assert_user_error(r, "exists")


def test_sample_and_dataset_info(tmp_path):
    out = tmp_path / "ds"
    r = run("sample", "self-collision", "--n", "2000", "--strategy", "boundary", "--out", str(out),
            "--seed", "1", "--workers", "1", "--shard-size", "1000")
    assert r.exit_code == 0, r.output
    assert "collided 1000 (50.00 %)" in r.output and "configurations/s" in r.output
    assert "1–5 cm" in r.output
    r = run("dataset", "info", str(out), "--robot", "panda")
    assert r.exit_code == 0 and "checksums OK" in r.output
    # Dataset of another robot.
    _assert_user_error(run("dataset", "info", str(out), "--robot", "ur5"), "made for robot")


def test_sample_bad_inputs(tmp_path, panda):
    _assert_user_error(run("sample", "self-collision", "--n", "0", "--out", str(tmp_path / "a")),
                       "--n must be a positive")
    assert not (tmp_path / "a").exists()
    _assert_user_error(
        run("sample", "self-collision", "--n", "10", "--out", str(tmp_path / "b"),
            "--urdf", str(tmp_path / "missing.urdf")),
        "URDF file not found",
    )
    _assert_user_error(
        run("sample", "self-collision", "--n", "10", "--strategy", "sideways",
            "--out", str(tmp_path / "c")),
        "unknown strategy",
    )
    bad = tmp_path / "bad.urdf"
    bad.write_text(panda.urdf_path.read_text().replace("collision/link2.stl", "nowhere/l2.stl"))
    _assert_user_error(
        run("sample", "self-collision", "--n", "10", "--out", str(tmp_path / "d"),
            "--urdf", str(bad)),
        "nowhere/l2.stl",
    )
    srdf = tmp_path / "bad.srdf"
    srdf.write_text('<robot name="x"><disable_collisions link1="foo" link2="bar"/></robot>')
    _assert_user_error(
        run("sample", "self-collision", "--n", "10", "--out", str(tmp_path / "e"),
            "--srdf", str(srdf)),
        "foo",
    )


def test_existing_output_made_with_other_config(tmp_path):
    out = tmp_path / "ds"
    args = ["sample", "self-collision", "--n", "500", "--out", str(out), "--workers", "1",
            "--shard-size", "500"]
    assert run(*args).exit_code == 0
    before = (out / "shard-00000.npy").read_bytes()
    _assert_user_error(run(*args[:-2], "--shard-size", "250"), "different configuration")
    _assert_user_error(run(*args, "--robot", "ur5"), "different configuration")
    assert (out / "shard-00000.npy").read_bytes() == before


def test_corrupted_shard_cli(tmp_path):
    out = tmp_path / "ds"
    assert run("sample", "self-collision", "--n", "300", "--out", str(out), "--workers", "1",
               "--shard-size", "300").exit_code == 0
    shard = out / "shard-00000.npy"
    shard.write_bytes(shard.read_bytes()[:-8] + b"\0" * 8)
    _assert_user_error(run("dataset", "info", str(out)), "fails its checksum")


def test_sample_any_urdf_without_srdf_computes_pairs(tmp_path, ur5):
    out = tmp_path / "ur5ds"
    r = run("sample", "self-collision", "--n", "200", "--out", str(out), "--workers", "1",
            "--urdf", str(ur5.urdf_path), "--shard-size", "200")
    assert r.exit_code == 0, r.output
    assert (out / "robot.srdf").is_file()
    m = json.loads((out / "manifest.json").read_text())
    assert m["robot"]["srdf_sha256"] is not None and len(m["robot"]["joint_names"]) == 6
    # The same --urdf later finds the pairs the sampler computed (DIR/robot.srdf).
    from boundary_learn_cli._common import robot_for_artifact

    _, rob = robot_for_artifact(m["robot"], None, None, ur5.urdf_path, None, what="x",
                                dataset_dir=out)
    assert rob.srdf_sha256 == m["robot"]["srdf_sha256"]
    r = run("dataset", "info", str(out), "--urdf", str(ur5.urdf_path))
    assert r.exit_code == 0 and "checksums OK" in r.output, r.output


@pytest.mark.slow
@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_bench_sampling_json(name):
    r = run("bench", "sampling", "--robot", name, "--n", "4000", "--n-naive", "400", "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    for k in ("ours_vs_naive_fcl", "ours_vs_coal", "distance_ours_vs_naive_fcl"):
        assert res["ratios"][k] > 0
    assert res["agreement"]["labels_ours_vs_coal"] == 1.0
    assert res["agreement"]["labels_ours_vs_naive"] == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_bench_jsdf_json(name):
    r = run("bench", "jsdf", "--robot", name, "--n-points", "3000", "--n-baseline", "200",
            "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    assert set(res["ratios"]) >= {"ours_vs_trimesh", "ours_vs_fcl"}
    assert res["ratios"]["ours_vs_trimesh"] > 1.0
    for v in res["per_link"].values():
        assert v["max_abs_diff_m"]["trimesh_bruteforce_unsigned"] < 1e-9


def test_train_and_evaluate_cli(tmp_path):
    data = tmp_path / "d"
    assert run("sample", "self-collision", "--n", "600", "--strategy", "boundary", "--out",
               str(data), "--workers", "1", "--shard-size", "300").exit_code == 0
    model = tmp_path / "m.npz"
    r = run("train", "sca", "--data", str(data), "--out", str(model), "--arch", "16,16",
            "--epochs", "2", "--device", "cpu")
    assert r.exit_code == 0, r.output
    r = run("evaluate", str(model), "--data", str(data), "--json")
    assert r.exit_code == 0, r.output
    assert "near_boundary" in json.loads(r.output)
    _assert_user_error(run("train", "sca", "--data", str(data), "--out", str(model),
                           "--arch", "16,x"), "--arch")
    _assert_user_error(run("evaluate", str(tmp_path / "none.npz"), "--data", str(data)),
                       "model file not found")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    _assert_user_error(run("evaluate", str(bad), "--data", str(data)), "not a readable")


# ------------------------------------------------------------------ robot options, per arm
ROBOTS = ["panda", "ur5"]
OTHER = {"panda": "ur5", "ur5": "panda"}


@pytest.fixture(scope="module", params=ROBOTS)
def arm(request, tmp_path_factory):
    """Tiny datasets and models of one bundled arm, made through the CLI with --robot."""
    name = request.param
    base = tmp_path_factory.mktemp(f"cli_{name}")
    sc, js = base / "sc", base / "jsdf"
    r = run("sample", "self-collision", "--robot", name, "--n", "200", "--strategy", "boundary",
            "--shard-size", "200", "--workers", "1", "--seed", "3", "--out", str(sc))
    assert r.exit_code == 0, r.output
    r = run("sample", "jsdf", "--robot", name, "--configs", "2", "--points-per-config", "20",
            "--configs-per-shard", "2", "--workers", "1", "--out", str(js))
    assert r.exit_code == 0, r.output
    sca = base / f"{name}_sca.npz"
    r = run("train", "sca", "--robot", name, "--data", str(sc), "--out", str(sca), "--arch", "8",
            "--epochs", "1", "--device", "cpu")
    assert r.exit_code == 0, r.output
    return {"name": name, "base": base, "sc": sc, "jsdf": js, "sca": sca}


def test_robot_info_prints_profile_facts(arm):
    from boundary_learn.robot.profile import RobotProfile

    prof = RobotProfile.bundled(arm["name"])
    r = run("robot", "info", "--robot", arm["name"], "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.output)
    facts = info["profile"]
    assert facts["home"] == pytest.approx(list(prof.home))
    assert facts["end_effector"] == prof.end_effector == info["end_effector"]
    assert facts["models"]["sca"] == prof.model_file("sca")
    assert facts["limits"]["velocity_rad_s"] == pytest.approx(list(prof.limits["velocity"]))
    r = run("robot", "info", "--robot", arm["name"])
    assert r.exit_code == 0, r.output
    assert prof.model_file("jsdf") in r.output and "limits source" in r.output
    assert prof.end_effector in r.output


def test_sample_and_dataset_info_take_the_robot_options(arm):
    from boundary_learn.robot.profile import BUNDLED_DIR

    m = json.loads((arm["sc"] / "manifest.json").read_text())
    assert m["robot"]["name"] == arm["name"] and m["counts"]["rows"] == 200
    assert json.loads((arm["jsdf"] / "manifest.json").read_text())["robot"]["name"] == arm["name"]
    for opts in (["--robot", arm["name"]], ["--profile", str(BUNDLED_DIR / f"{arm['name']}.toml")],
                 []):
        r = run("dataset", "info", str(arm["sc"]), *opts)
        assert r.exit_code == 0 and "checksums OK" in r.output, r.output
    _assert_user_error(run("dataset", "info", str(arm["sc"]), "--robot", OTHER[arm["name"]]),
                       "made for robot")
    _assert_user_error(run("dataset", "info", str(arm["sc"]), "--robot", arm["name"],
                           "--urdf", str(arm["sc"] / "x.urdf")), "give one of --robot")


def test_train_sca_and_evaluate_take_the_robot_options(arm, tmp_path):
    assert arm["sca"].is_file()
    r = run("evaluate", str(arm["sca"]), "--data", str(arm["sc"]), "--robot", arm["name"],
            "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["rows"] == 200
    other = OTHER[arm["name"]]
    _assert_user_error(run("evaluate", str(arm["sca"]), "--data", str(arm["sc"]), "--robot",
                           other), "trained for robot")
    _assert_user_error(run("train", "sca", "--robot", other, "--data", str(arm["sc"]), "--out",
                           str(tmp_path / "x.npz"), "--epochs", "1"), "made for robot")
    assert not (tmp_path / "x.npz").exists()


def test_train_jsdf_and_evaluate_take_the_robot_options(arm, tmp_path):
    out = tmp_path / "j.npz"
    r = run("train", "jsdf", "--robot", arm["name"], "--data", str(arm["jsdf"]), "--out",
            str(out), "--arch", "8", "--epochs", "1", "--device", "cpu")
    assert r.exit_code == 0, r.output
    r = run("evaluate", str(out), "--data", str(arm["jsdf"]), "--robot", arm["name"], "--json")
    assert r.exit_code == 0, r.output
    assert "worst_near_mae_cm" in json.loads(r.output)
    _assert_user_error(run("train", "jsdf", "--robot", OTHER[arm["name"]], "--data",
                           str(arm["jsdf"]), "--out", str(tmp_path / "k.npz")), "made for robot")


def test_certify_takes_the_robot_options(arm):
    args = ["certify", str(arm["sca"]), "--n", "40", "--n-uniform", "0", "--n-near", "0",
            "--no-search", "--json"]
    for opts in ([], ["--robot", arm["name"]]):  # default: the model's own (bundled) robot
        r = run(*args, *opts)
        assert r.exit_code == 0, r.output
        assert json.loads(r.output)["level_set"]["n"] == 40
    _assert_user_error(run(*args, "--robot", OTHER[arm["name"]]), "trained for robot")


def test_train_jsdf_for_a_robot_that_is_not_bundled(arm, tmp_path):
    """The whole JSDF path from a profile written by `robot init` (a robot no bundled profile
    names): train jsdf refused it before; now --profile carries it."""
    from boundary_learn.robot.profile import RobotProfile

    bundled = RobotProfile.bundled(arm["name"])
    prof = tmp_path / "my.toml"
    locks = [f"--lock={j}={v}" for j, v in bundled.locked_joints.items()]
    r = run("robot", "init", "--urdf", str(bundled.urdf_path), "--srdf",
            str(bundled.srdf_path), "--name", f"my{arm['name']}", "--out", str(prof), *locks)
    assert r.exit_code == 0, r.output
    data, out = tmp_path / "js", tmp_path / "m.npz"
    r = run("sample", "jsdf", "--profile", str(prof), "--configs", "2", "--points-per-config",
            "20", "--configs-per-shard", "2", "--workers", "1", "--out", str(data))
    assert r.exit_code == 0, r.output
    train = ["train", "jsdf", "--data", str(data), "--out", str(out), "--arch", "8", "--epochs",
             "1", "--device", "cpu"]
    _assert_user_error(run(*train), "not a bundled robot")
    r = run(*train, "--profile", str(prof))
    assert r.exit_code == 0, r.output
    r = run("evaluate", str(out), "--data", str(data), "--profile", str(prof), "--json")
    assert r.exit_code == 0, r.output
    assert set(json.loads(r.output)["per_link"]) == set(
        json.loads((data / "manifest.json").read_text())["link_names"])


@pytest.mark.slow
@pytest.mark.parametrize("name", ROBOTS)
def test_bench_evaluator_uses_the_profile_model_files(name, tmp_path):
    import shutil

    from boundary_learn.robot.profile import RobotProfile

    prof = RobotProfile.bundled(name)
    sc, js = tmp_path / "sc", tmp_path / "js"
    assert run("sample", "self-collision", "--robot", name, "--n", "200", "--strategy",
               "boundary", "--shard-size", "200", "--workers", "1", "--out", str(sc)
               ).exit_code == 0
    assert run("sample", "jsdf", "--robot", name, "--configs", "2", "--points-per-config", "20",
               "--workers", "1", "--out", str(js)).exit_code == 0
    md = tmp_path / "models"
    for kind, data in (("sca", sc), ("jsdf", js)):
        r = run("train", kind, "--data", str(data), "--out", str(tmp_path / f"{kind}.npz"),
                "--arch", "8", "--epochs", "1", "--device", "cpu")
        assert r.exit_code == 0, r.output
        md.mkdir(exist_ok=True)
        shutil.copy(tmp_path / f"{kind}.npz", prof.model_path(kind, md))
    r = run("bench", "evaluator", "--robot", name, "--model-dir", str(md), "--batch", "10",
            "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["ratios"]["sca_single_vs_autograd"] > 0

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


@pytest.mark.slow
def test_bench_sampling_json():
    r = run("bench", "sampling", "--n", "4000", "--n-naive", "400", "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    for k in ("ours_vs_naive_fcl", "ours_vs_coal", "distance_ours_vs_naive_fcl"):
        assert res["ratios"][k] > 0
    assert res["agreement"]["labels_ours_vs_coal"] == 1.0
    assert res["agreement"]["labels_ours_vs_naive"] == 1.0


@pytest.mark.slow
def test_bench_jsdf_json():
    r = run("bench", "jsdf", "--n-points", "3000", "--n-baseline", "200", "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    assert set(res["ratios"]) >= {"ours_vs_trimesh", "ours_vs_fcl"}
    assert res["ratios"]["ours_vs_trimesh"] > 1.0
    for v in res["per_link"].values():
        assert v["max_abs_diff_m"]["trimesh_bruteforce_unsigned"] < 1e-9


def test_train_and_evaluate_cli(tmp_path):
    data = tmp_path / "d"
    assert run("sample", "self-collision", "--n", "2000", "--strategy", "boundary", "--out",
               str(data), "--workers", "1", "--shard-size", "1000").exit_code == 0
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

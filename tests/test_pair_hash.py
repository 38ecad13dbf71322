"""The checked link-pair set as part of the robot identity: RobotModel.pair_set_sha256, recorded
in dataset manifests and model files, checked wherever the URDF hash is (load a model for a robot,
evaluate a model on a dataset, train/test sets, refine); older artefacts keep loading."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from boundary_learn.dataset import DatasetWriter, check_robot, load_dataset, read_manifest
from boundary_learn.dataset.identity import pair_set_sha256, recorded_pairs
from boundary_learn.errors import DatasetConfigMismatchError, RobotMismatchError
from boundary_learn.export import load_model, write_model_file
from boundary_learn.export.base import mlp_to_arrays
from boundary_learn.export.tanh_core import MLPWeights
from boundary_learn.robot.srdf import DisabledPair
from boundary_learn.sampling.self_collision import fields_for

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ("panda", "ur5")
SHIPPED_MANIFESTS = sorted((ROOT / "datasets").glob("*/manifest.json"))
SHIPPED_MODELS = sorted((ROOT / "models").glob("*.npz"))


@pytest.fixture(scope="module")
def robots(panda, ur5):
    return {"panda": panda, "ur5": ur5}


def _other_pairs(robot):
    """``robot`` with other checked pairs: its first allowed pair disabled and, where the SRDF
    disables any, its first disabled pair enabled (what another SRDF would do)."""
    allowed = robot.allowed_pairs
    disabled = dict(robot.disabled_pairs)
    off = allowed[0]
    disabled[off] = "Never"
    on = next(iter(sorted(robot.disabled_pairs)), None)
    if on is not None:
        disabled.pop(on)
    return robot.with_disabled_pairs([DisabledPair(a, b, r) for (a, b), r in disabled.items()]), \
        off, on


def _model_file(path: Path, robot, identity=None) -> Path:
    rng = np.random.default_rng(0)
    n = robot.n_joints
    net = MLPWeights((rng.standard_normal((8, n)), rng.standard_normal((1, 8))),
                     (rng.standard_normal(8), rng.standard_normal(1)))
    meta = {"kind": "sca", "form": "classification", "metrics": {},
            "robot": identity if identity is not None else robot.identity()}
    return write_model_file(path, mlp_to_arrays(net), meta)


def _dataset(out: Path, robot, *, old_style: bool = False, shards: int = 1,
             write: tuple[int, ...] = (0,)) -> Path:
    """A small self-collision dataset (random rows, labels irrelevant here). ``old_style``:
    the manifest as written before robot blocks recorded the pair set."""
    w = DatasetWriter(out, kind="self_collision", robot=robot.identity(),
                      config={"sampler": {"n": 4 * shards},
                              "allowed_pairs": [list(p) for p in robot.allowed_pairs]},
                      fields=fields_for(robot), n_shards=shards)
    rng = np.random.default_rng(1)
    for i in write:
        w.write_shard(i, {"q": rng.uniform(robot.lower, robot.upper, (4, robot.n_joints)),
                          "collided": np.zeros(4, bool), "min_distance": np.full(4, 0.1)})
    if len(write) == shards:
        w.finish({"rows": 4 * shards})
    if old_style:
        mp = out / "manifest.json"
        m = json.loads(mp.read_text())
        for k in ("allowed_pairs", "pair_set_sha256"):
            m["robot"].pop(k)
        mp.write_text(json.dumps(m, indent=2))
    return out


def test_hash_is_order_free_and_changes_with_the_set() -> None:
    pairs = [("b", "c"), ("a", "b"), ("a", "c")]
    h = pair_set_sha256(pairs)
    assert h == pair_set_sha256([("c", "b"), ("a", "c"), ("b", "a"), ("a", "b")])
    assert len(h) == 64 and h != pair_set_sha256(pairs[:2])
    assert h != pair_set_sha256([*pairs, ("c", "d")])


@pytest.mark.parametrize("name", ROBOTS)
def test_robot_identity_records_the_pair_set(robots, name: str) -> None:
    r = robots[name]
    ident = r.identity()
    assert ident["allowed_pairs"] == [list(p) for p in r.allowed_pairs]
    assert ident["pair_set_sha256"] == r.pair_set_sha256 == pair_set_sha256(r.allowed_pairs)
    other, off, _ = _other_pairs(r)
    assert off not in other.allowed_pairs and other.pair_set_sha256 != r.pair_set_sha256
    assert r.pair_set_sha256 == pair_set_sha256(r.allowed_pairs)  # the original is unchanged
    assert robots["panda"].pair_set_sha256 != robots["ur5"].pair_set_sha256


@pytest.mark.parametrize("path", SHIPPED_MANIFESTS, ids=lambda p: p.parent.name)
def test_shipped_manifests_still_match_their_robot(robots, path: Path) -> None:
    raw = json.loads(path.read_text())
    if raw.get("kind") == "pair_distances":  # a pair-data card (one .npz, not a shard folder)
        robot = robots[raw["robot"]["name"]]
        check_robot(raw["robot"], robot.identity(), what=str(path.parent), pairs=True)
        assert [tuple(p) for p in raw["pairs"]] == robot.allowed_pairs
        return
    m = read_manifest(path.parent)
    robot = robots[m["robot"]["name"]]
    raw = json.loads(path.read_text())
    check_robot(m["robot"], robot.identity(), what=str(path.parent),
                pairs=m["kind"] != "jsdf")
    if raw["config"].get("allowed_pairs") is not None:
        # filled in from config.allowed_pairs: the bundled robot's pairs
        assert m["robot"]["pair_set_sha256"] == robot.pair_set_sha256
        assert recorded_pairs(raw["robot"], raw["config"])[1] == robot.pair_set_sha256


@pytest.mark.parametrize("path", SHIPPED_MODELS, ids=lambda p: p.name)
def test_shipped_models_still_load_for_their_robot(robots, path: Path) -> None:
    from boundary_learn.export.modelfile import read_model_file
    from boundary_learn.export.svm import load_svm

    meta, _ = read_model_file(path)
    robot = robots[meta["robot"]["name"]]
    m = load_svm(path, robot=robot) if meta["kind"] == "sca_svm" else load_model(path, robot=robot)
    assert m.pair_set_sha256 in (None, robot.pair_set_sha256)
    if m.pair_set_sha256 is None and meta["kind"] != "sca_svm":
        load_model(path, robot=_other_pairs(robot)[0])  # from before pairs were recorded: skipped


@pytest.mark.parametrize("name", ROBOTS)
def test_model_with_other_pairs_than_the_dataset_is_a_clear_error(robots, name, tmp_path):
    """The issue's example: a model trained with other allowed pairs, evaluated on a dataset
    with the bundled pairs, silently scored 46 %; now every check names the differing pairs."""
    robot = robots[name]
    other, off, on = _other_pairs(robot)
    model = _model_file(tmp_path / "m.npz", other)
    data = _dataset(tmp_path / "d", robot, old_style=True)  # a manifest from before the field
    ds = load_dataset(data, robot=robot)  # the dataset is fine for the bundled robot
    m = load_model(model, robot=other)  # and the model for the robot it was trained with
    with pytest.raises(RobotMismatchError) as e:
        check_robot(ds.manifest["robot"], m.meta["robot"], what=f"dataset {data}",
                    other=f"model {model}")  # train evaluate MODEL --data DATA
    msg = str(e.value)
    assert "\n" not in msg and "checked link pairs" in msg and "SRDF" in msg
    assert f"only dataset {data} checks {off[0]}–{off[1]}" in msg
    if on is not None:
        assert f"only model {model} checks {on[0]}–{on[1]}" in msg
    with pytest.raises(RobotMismatchError, match=f"only robot '{name}' checks {off[0]}–{off[1]}"):
        load_model(model, robot=robot)
    with pytest.raises(RobotMismatchError, match="checked link pairs"):
        load_dataset(data, robot=other)


def test_cli_evaluate_refuses_a_model_with_other_pairs(panda, tmp_path) -> None:
    from typer.testing import CliRunner

    from boundary_learn_cli.main import app

    other, off, _ = _other_pairs(panda)
    model = _model_file(tmp_path / "m.npz", other)
    data = _dataset(tmp_path / "d", panda)
    r = CliRunner().invoke(app, ["evaluate", str(model), "--data", str(data)],
                           env={"COLUMNS": "200"})
    assert r.exit_code != 0 and "Traceback" not in r.output
    out = " ".join(r.output.split())
    assert "checked link pairs" in out and f"checks {off[0]}–{off[1]}" in out
    assert "only model" in out  # names the model, not just "the robot"


def test_refine_checks_the_pair_set(panda, tmp_path) -> None:
    from boundary_learn.training.refine import RefineConfig, refine

    other, _, _ = _other_pairs(panda)
    model = _model_file(tmp_path / "m.npz", panda)
    data = _dataset(tmp_path / "d", panda, old_style=True)
    with pytest.raises(RobotMismatchError, match="checked link pairs"):
        refine(model, data, tmp_path / "r.npz", RefineConfig(), robot=other)
    other_model = _model_file(tmp_path / "o.npz", other)
    with pytest.raises(RobotMismatchError, match=f"dataset {data} was made with another set"):
        refine(other_model, data, tmp_path / "r.npz", RefineConfig(), robot=other)


def test_test_set_with_other_pairs_is_refused(panda, tmp_path) -> None:
    from boundary_learn.training.validate import check_test_set

    other, _, _ = _other_pairs(panda)
    train = load_dataset(_dataset(tmp_path / "train", panda))
    check_test_set(_dataset(tmp_path / "same", panda, old_style=True), option="--uniform-test",
                   kind="self_collision", train=train)
    with pytest.raises(RobotMismatchError, match="checked link pairs"):
        check_test_set(_dataset(tmp_path / "t", other), option="--uniform-test",
                       kind="self_collision", train=train)


def test_older_model_without_pairs_skips_the_check(panda, tmp_path) -> None:
    ident = panda.identity()
    for k in ("allowed_pairs", "pair_set_sha256"):
        ident.pop(k)
    model = _model_file(tmp_path / "m.npz", panda, identity=ident)
    other, _, _ = _other_pairs(panda)
    assert load_model(model, robot=other).pair_set_sha256 is None
    ds = load_dataset(_dataset(tmp_path / "d", panda))
    check_robot(ds.manifest["robot"], ident, what="dataset")


def test_resume_of_an_older_manifest_and_jsdf_blocks(panda, tmp_path) -> None:
    """A dataset begun before the field existed resumes under the new identity (its pairs
    compare through config.allowed_pairs); other pairs are refused; jsdf blocks carry none."""
    out = _dataset(tmp_path / "d", panda, old_style=True, shards=2, write=(0,))
    before = (out / "manifest.json").read_text()
    w = DatasetWriter(out, kind="self_collision", robot=panda.identity(),
                      config={"sampler": {"n": 8},
                              "allowed_pairs": [list(p) for p in panda.allowed_pairs]},
                      fields=fields_for(panda), n_shards=2)
    assert w.pending() == [1]
    assert (out / "manifest.json").read_text() == before  # not rewritten on open
    other, _, _ = _other_pairs(panda)
    with pytest.raises(DatasetConfigMismatchError, match="allowed_pairs"):
        DatasetWriter(out, kind="self_collision", robot=other.identity(),
                      config={"sampler": {"n": 8},
                              "allowed_pairs": [list(p) for p in other.allowed_pairs]},
                      fields=fields_for(panda), n_shards=2)
    j = DatasetWriter(tmp_path / "j", kind="jsdf", robot=panda.identity(), config={},
                      fields=[{"name": "q", "dtype": "<f8", "shape": [7]}], n_shards=1)
    stored = json.loads((tmp_path / "j" / "manifest.json").read_text())["robot"]
    assert "pair_set_sha256" not in stored and "allowed_pairs" not in stored
    assert j.manifest["robot"]["urdf_sha256"] == panda.urdf_sha256


def test_jsdf_model_files_leave_the_pair_set_out(panda, tmp_path) -> None:
    from boundary_learn.export.modelfile import read_model_file

    p = write_model_file(tmp_path / "j.npz", {"W0": np.zeros((1, 3))},
                         {"kind": "jsdf", "robot": panda.identity()})
    assert "pair_set_sha256" not in read_model_file(p)[0]["robot"]
    s = _model_file(tmp_path / "s.npz", panda)
    assert read_model_file(s)[0]["robot"]["pair_set_sha256"] == panda.pair_set_sha256


def test_worker_robot_check_compares_the_pair_set():
    """A sampling worker whose robot has other allowed pairs than the driver's is refused
    (same URDF/SRDF files, e.g. another toolkit version's automatic disabling)."""
    from boundary_learn.errors import RobotMismatchError
    from boundary_learn.robot import RobotModel
    from boundary_learn.sampling.backends import check_same_robot

    ur5 = RobotModel.from_preset("ur5")
    check_same_robot(ur5, ur5.identity())
    other = dict(ur5.identity(), pair_set_sha256="0" * 64)
    with pytest.raises(RobotMismatchError, match="pair_set_sha256"):
        check_same_robot(ur5, other)
    legacy = {k: v for k, v in ur5.identity().items() if k != "pair_set_sha256"}
    check_same_robot(ur5, legacy)  # a driver of an older version: no pair hash to compare

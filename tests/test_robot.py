"""Robot model: joints and limits, SRDF, meshes, FK cross-checked against independent code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from boundary_learn.errors import MeshNotFoundError, RobotModelError, SrdfError
from boundary_learn.robot import RobotModel, read_srdf, write_srdf
from boundary_learn.robot.srdf import DisabledPair

PANDA_LOWER = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
PANDA_UPPER = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]


def test_panda_joints_limits_links(panda):
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    np.testing.assert_allclose(panda.lower, PANDA_LOWER)
    np.testing.assert_allclose(panda.upper, PANDA_UPPER)
    np.testing.assert_allclose(panda.effort, [87, 87, 87, 87, 12, 12, 12])
    assert panda.collision_links[:8] == [f"panda_link{i}" for i in range(8)]
    assert set(panda.collision_links[8:]) == {"panda_hand", "panda_leftfinger", "panda_rightfinger"}
    assert panda.end_effector == "panda_hand_tcp"
    for g in panda.geometry.values():
        for p in g.pieces:
            assert p.is_watertight
    ident = panda.identity()
    assert len(ident["urdf_sha256"]) == 64 and ident["joint_names"][0] == "panda_joint1"


def test_srdf_pairs(panda):
    assert len(panda.disabled_pairs) == 35
    assert len(panda.all_pairs) == 55
    assert len(panda.allowed_pairs) == 20
    assert ("panda_link0", "panda_link1") in panda.disabled_pairs
    assert ("panda_link0", "panda_link5") in panda.allowed_pairs
    assert panda.disabled_pairs[("panda_hand", "panda_link7")] == "Adjacent"


def test_fk_numpy_vs_pytorch_kinematics(panda, rng):
    q = panda.sample_uniform(rng, 500)
    ours = panda.fk(q)
    pk64 = panda.fk_torch(torch.tensor(q, dtype=torch.float64)).numpy()
    pk32 = panda.fk_torch(torch.tensor(q, dtype=torch.float32)).numpy()
    assert ours.shape == (500, 11, 4, 4)
    assert np.abs(ours - pk64).max() < 1e-6
    assert np.abs(ours - pk32).max() < 1e-5
    # Batched equals the per-sample loop.
    loop = np.stack([panda.fk(qk) for qk in q[:20]])
    np.testing.assert_allclose(loop, ours[:20], atol=1e-15)


def test_fk_vs_pinocchio(panda, rng):
    import pinocchio as pin

    from boundary_learn.robot.pinocchio_model import build_pinocchio

    pr = build_pinocchio(panda)
    q = panda.sample_uniform(rng, 300)
    ours = panda.fk(q)
    err = 0.0
    fids = [pr.model.getFrameId(n) for n in panda.collision_links]
    for k, qk in enumerate(q):
        pin.framesForwardKinematics(pr.model, pr.data, qk)
        for li, fid in enumerate(fids):
            err = max(err, float(np.abs(pr.data.oMf[fid].homogeneous - ours[k, li]).max()))
    assert err < 1e-6


def test_fk_rejects_bad_q(panda):
    with pytest.raises(ValueError, match="shape"):
        panda.fk(np.zeros(6))
    with pytest.raises(ValueError, match="non-finite"):
        panda.fk(np.full(7, np.nan))


def test_any_urdf_ur5(ur5, rng):
    assert ur5.n_joints == 6
    assert len(ur5.collision_links) >= 6
    q = ur5.sample_uniform(rng, 50)
    pk = ur5.fk_torch(torch.tensor(q)).numpy()
    assert np.abs(ur5.fk(q) - pk).max() < 1e-6


def test_missing_urdf(tmp_path):
    with pytest.raises(RobotModelError, match="URDF file not found"):
        RobotModel.from_urdf(tmp_path / "nope.urdf")


def _copy_panda_urdf(panda, tmp_path: Path, replace: tuple[str, str] | None = None) -> Path:
    text = panda.urdf_path.read_text()
    if replace:
        text = text.replace(*replace)
    p = tmp_path / "robot.urdf"
    p.write_text(text)
    return p


def test_mesh_path_that_does_not_resolve(panda, tmp_path):
    p = _copy_panda_urdf(panda, tmp_path, ("collision/link3.stl", "collision/link3_missing.stl"))
    with pytest.raises(MeshNotFoundError, match=r"panda_link3.*link3_missing\.stl"):
        RobotModel.from_urdf(p)


def test_srdf_unknown_links(panda, tmp_path):
    srdf = tmp_path / "bad.srdf"
    write_srdf(srdf, "panda", [DisabledPair("panda_link1", "elbow_of_another_robot", "Never")])
    with pytest.raises(SrdfError, match="elbow_of_another_robot"):
        RobotModel.from_urdf(panda.urdf_path, srdf)


def test_srdf_round_trip(panda, tmp_path):
    pairs = read_srdf(panda.srdf_path)
    out = write_srdf(tmp_path / "x.srdf", "panda", pairs)
    again = read_srdf(out, known_links=panda.tree.link_names)
    assert sorted(p.key for p in again) == sorted(p.key for p in pairs)
    assert {p.key: p.reason for p in again} == {p.key: p.reason for p in pairs}


def test_srdf_not_xml(tmp_path):
    bad = tmp_path / "bad.srdf"
    bad.write_text("<robot")
    with pytest.raises(SrdfError, match="not valid XML"):
        read_srdf(bad)


def test_bundled_arms_have_no_continuous_joints_or_open_meshes(arm):
    """The intake steps for other arms leave the bundled ones as they were: Pinocchio's
    configuration is q itself, every mesh is closed (nothing repaired or replaced by a hull)
    and the pairs disabled on load are only the documented ones."""
    pytest.importorskip("pinocchio")
    from boundary_learn.robot.pinocchio_model import build_pinocchio
    from boundary_learn.sampling.jsdf import jsdf_geometry_notes

    prof, robot = arm
    pr = build_pinocchio(robot)
    assert pr.config.identity and pr.model.nq == pr.model.nv == robot.n_joints
    q = robot.sample_uniform(np.random.default_rng(0), 5)
    np.testing.assert_array_equal(pr.config.to_pinocchio(q), q)
    assert jsdf_geometry_notes(robot) == []
    assert all(p.is_watertight for g in robot.geometry.values() for p in g.pieces)
    expected = {"panda": set(), "ur5": {("ee_link", "wrist_3_link"), ("ee_link", "wrist_2_link")}}
    assert set(robot.auto_disabled_pairs) == expected[prof.name]

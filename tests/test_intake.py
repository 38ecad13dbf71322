"""Robot intake of an arbitrary URDF: continuous joints, non-watertight meshes, fixed-joint-attached
links touching their parent, and meshes MuJoCo cannot read — on a small synthetic arm written in
a temporary folder, and a smoke test on the Kinova of example-robot-data."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from boundary_learn.robot.model import RobotModel

# Link geometry (m). Every link is a box along its z axis from 0.02 to L - 0.02, so that
# neighbours joined by a revolute joint have a 4-cm gap at the joint; "tool" sits on the end of
# l3 through a fixed joint and overlaps it by 1 cm (in contact in every configuration).
L = 0.3
W = 0.04


def _inertial() -> str:
    return ('<inertial><origin xyz="0 0 0.15"/><mass value="1.0"/>'
            '<inertia ixx="0.01" iyy="0.01" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial>')


def _mesh_link(name: str, filename: str) -> str:
    return (f'<link name="{name}">{_inertial()}<collision><geometry>'
            f'<mesh filename="{filename}"/></geometry></collision></link>')


def _box_faces(mesh: trimesh.Trimesh, drop: tuple[tuple[int, int], ...]) -> np.ndarray:
    """Faces of a box mesh without those whose normal is +/- along the (axis, sign) pairs."""
    keep = np.ones(len(mesh.faces), dtype=bool)
    for axis, sign in drop:
        keep &= ~(sign * mesh.face_normals[:, axis] > 0.5)
    return np.asarray(mesh.faces[keep])


ARM = """<?xml version="1.0"?>
<robot name="intake_arm">
  <link name="base">{inertial}<collision><geometry><box size="0.2 0.2 0.1"/></geometry>
    </collision></link>
  <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit effort="10" velocity="1"/></joint>
  {l1}
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 {L}"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10" velocity="1"/></joint>
  {l2}
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0 {L}"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10" velocity="1"/></joint>
  {l3}
  <joint name="tool_mount" type="fixed"><parent link="l3"/><child link="tool"/>
    <origin xyz="0 0 {L}"/></joint>
  <link name="tool">{inertial}<collision><geometry><box size="0.06 0.06 0.06"/></geometry>
    </collision></link>
</robot>
"""


@pytest.fixture(scope="module")
def arm_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """l1: closed box as COLLADA (.dae, MuJoCo cannot read it); l2: box with its top face
    missing (.stl, repairable: a quad hole); l3: box with its top and +x faces missing (.stl,
    not repairable: one 6-edge hole), used through its convex hull."""
    d = tmp_path_factory.mktemp("intake_arm")
    box = trimesh.creation.box(extents=[W, W, L - 0.04])
    box.apply_translation([0.0, 0.0, L / 2])
    box.export(d / "l1.dae")
    trimesh.Trimesh(box.vertices, _box_faces(box, ((2, 1),)), process=False).export(
        d / "open1.stl")
    trimesh.Trimesh(box.vertices, _box_faces(box, ((2, 1), (0, 1))), process=False).export(
        d / "open2.stl")
    (d / "synth.urdf").write_text(ARM.format(
        inertial=_inertial(), L=L, l1=_mesh_link("l1", "l1.dae"),
        l2=_mesh_link("l2", "open1.stl"), l3=_mesh_link("l3", "open2.stl")))
    return d


@pytest.fixture(scope="module")
def synth(arm_dir: Path) -> RobotModel:
    """The synthetic arm (module-scoped; conftest's `arm` is the bundled arms)."""
    return RobotModel.from_urdf(arm_dir / "synth.urdf", end_effector="tool")


# ---------------------------------------------------------------- (a) continuous joint
def test_continuous_joint_range_and_fk(synth):
    torch = pytest.importorskip("torch")
    assert synth.joint_names == ("j1", "j2", "j3")
    # continuous: sampled on [-pi, pi] (finite), revolute: the URDF limits
    np.testing.assert_allclose(synth.lower, [-np.pi, -2.0, -2.0])
    np.testing.assert_allclose(synth.upper, [np.pi, 2.0, 2.0])
    q = synth.sample_uniform(np.random.default_rng(0), 200, margin=0.2)
    assert np.isfinite(q).all() and q[:, 0].min() < -np.pi and q[:, 0].max() > np.pi
    ours = synth.fk(q)
    # (pytorch-kinematics parses the URDF origins in float32: 1e-6 as for the Panda)
    assert float(np.abs(ours - synth.fk_torch(torch.tensor(q)).numpy()).max()) < 1e-6
    # the continuous joint is periodic: q1 and q1 + 2 pi give the same poses
    q2 = q.copy()
    q2[:, 0] += 2 * np.pi
    np.testing.assert_allclose(synth.fk(q2), ours, atol=1e-12)


def test_continuous_joint_pinocchio(synth):
    pytest.importorskip("pinocchio")
    from boundary_learn.control.state import PinocchioDynamics
    from boundary_learn.robot.pinocchio_model import build_pinocchio, pinocchio_collided
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    pr = build_pinocchio(synth)
    cfg = pr.config
    assert (pr.model.nq, pr.model.nv) == (4, 3) and (cfg.nq, cfg.nv) == (4, 3)
    assert cfg.continuous.tolist() == [True, False, False] and not cfg.identity
    rng = np.random.default_rng(1)
    q = synth.sample_uniform(rng, 50, margin=0.5)
    qp = cfg.to_pinocchio(q)
    np.testing.assert_allclose(qp[:, 0] ** 2 + qp[:, 1] ** 2, 1.0)
    back = cfg.from_pinocchio(qp)
    np.testing.assert_allclose(back[:, 1:], q[:, 1:])
    np.testing.assert_allclose(np.exp(1j * back[:, 0]), np.exp(1j * q[:, 0]))
    assert np.all(np.abs(back[:, 0]) <= np.pi)
    # collision labels with the cos/sin configuration agree with FCL on the meshes
    lab = SelfCollisionLabeler(synth, "mesh")
    hits = lab.collided(q)
    assert 0 < hits.sum() < len(q)
    np.testing.assert_array_equal(pinocchio_collided(pr, q), hits)

    dyn = PinocchioDynamics.from_robot(synth)
    np.testing.assert_allclose(dyn.lower, synth.lower)
    np.testing.assert_allclose(dyn.upper, synth.upper)
    for qk in q[:5]:
        dq = rng.normal(size=3)
        st = dyn.compute(qk, dq)
        assert st.q.shape == (3,) and st.H.shape == (3, 3)
        np.testing.assert_allclose(st.x, synth.fk(qk, ["tool"])[0][:3, 3], atol=1e-12)
        eps = 1e-6
        jfd = np.stack([(dyn.compute(qk + eps * e, dq).x - dyn.compute(qk - eps * e, dq).x)
                        / (2 * eps) for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(st.J, jfd, atol=1e-8)
        ddq = dyn.forward_dynamics(qk, dq, st.G)
        np.testing.assert_allclose(st.H @ ddq, st.G - st.nle, atol=1e-9)
        np.testing.assert_allclose(dyn.frame_position(qk), st.x, atol=1e-12)
        np.testing.assert_allclose(dyn.frame_jacobian(qk)[:3], st.J, atol=1e-12)
    # the analytic sphere JSDF on the same model: gradient = finite differences in q (angles)
    from boundary_learn.control import SphereJSDF

    sph = SphereJSDF(dyn.model, ["l1", "l2", "l3"], radii=0.05)
    x, qk = np.array([0.3, 0.1, 0.5]), np.array([3.5, 0.4, -0.6])
    val, grad, _ = sph.evaluate(qk, x)
    np.testing.assert_allclose(val[2], np.linalg.norm(synth.fk(qk, ["l3"])[0][:3, 3] - x) - 0.05,
                               atol=1e-12)
    gfd = np.stack([(sph.evaluate(qk + 1e-6 * e, x)[0] - sph.evaluate(qk - 1e-6 * e, x)[0])
                    / 2e-6 for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(grad, gfd, atol=1e-8)
    np.testing.assert_allclose(sph.centres(qk)[2], synth.fk(qk, ["l3"])[0][:3, 3], atol=1e-12)


def test_continuous_joint_mujoco(synth, tmp_path, monkeypatch):
    mujoco = pytest.importorskip("mujoco")
    pytest.importorskip("pinocchio")
    from boundary_learn.control.state import PinocchioDynamics
    from boundary_learn.simulation.plant import MuJoCoPlant

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    plant = MuJoCoPlant(synth)
    m = plant.model
    assert [bool(m.jnt_limited[i]) for i in range(m.njnt)] == [False, True, True]
    dyn = PinocchioDynamics.from_robot(synth)
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "l3")
    for q in ([4.0, 0.3, -0.5], [-5.0, -1.0, 1.2]):  # beyond +/- pi: the hinge has no range
        plant.reset(np.array(q))
        np.testing.assert_allclose(plant.data.xpos[body], synth.fk(np.array(q), ["l3"])[0][:3, 3],
                                   atol=1e-12)
        np.testing.assert_allclose(plant.mass_matrix(), dyn.compute(q, np.zeros(3)).H,
                                   rtol=1e-6, atol=1e-9)
    plant.reset(np.array([3.0, 0.2, 0.1]), np.array([1.0, 0.0, 0.0]))
    for _ in range(300):
        plant.step(dyn.compute(plant.q, plant.dq).G, np.zeros(3))
    assert plant.q[0] > np.pi  # turned on through +pi, nothing clamped it


# ---------------------------------------------------------------- (b) non-watertight meshes
def test_open_mesh_repaired_on_load(synth):
    from boundary_learn.geometry import MeshSDF, signed_distance_problem

    l2 = synth.geometry["l2"].pieces[0]  # top face missing in the file: a quad hole, filled
    assert l2.is_watertight and len(l2.faces) == 12
    assert signed_distance_problem(l2.vertices, l2.faces) is None
    sdf = MeshSDF.from_trimesh(l2)
    np.testing.assert_allclose(sdf(np.array([0.0, 0.0, L / 2])), -W / 2, atol=1e-12)
    np.testing.assert_allclose(sdf(np.array([0.0, 0.0, L])), 0.02, atol=1e-12)
    l3 = synth.geometry["l3"].pieces[0]  # two faces missing: one 6-edge hole, stays open
    assert not l3.is_watertight
    assert "belong to only one face" in signed_distance_problem(l3.vertices, l3.faces)


def test_unrepairable_mesh_uses_convex_hull_with_one_warning(synth, arm_dir, tmp_path,
                                                             monkeypatch):
    import boundary_learn.sampling.jsdf as jsdf
    from boundary_learn.dataset.store import load_dataset
    from boundary_learn.geometry import MeshSDF

    monkeypatch.setattr(jsdf, "_WARNED", set())
    notes = jsdf.jsdf_geometry_notes(synth)
    assert len(notes) == 1 and "link l3" in notes[0] and str(arm_dir / "open2.stl") in notes[0]
    assert "convex hull" in notes[0]
    cfg = jsdf.JsdfSamplerConfig(configs=6, points_per_config=300, configs_per_shard=3, seed=2)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        jsdf.sample_jsdf(synth, cfg, tmp_path / "ds")
        jsdf.body_geometry(synth)  # again in the same process: no second warning
    lines = [str(w.message) for w in rec if "convex hull" in str(w.message)]
    assert lines == notes
    ds = load_dataset(tmp_path / "ds")
    assert ds.manifest["geometry_notes"] == notes
    # l3's distances are those of its hull (the closed box) in the l3 frame
    i = ds.link_names.index("l3")
    q, p, d = np.asarray(ds.q), np.asarray(ds.points), np.asarray(ds.distances)[:, i]
    t = synth.fk(q, ["l3"])[:, 0]
    local = np.einsum("bji,bj->bi", t[:, :3, :3], p - t[:, :3, 3])
    box = trimesh.creation.box(extents=[W, W, L - 0.04])
    box.apply_translation([0.0, 0.0, L / 2])
    # (the STL file holds float32 vertices: 1e-9 m apart from the float64 box)
    np.testing.assert_allclose(d, MeshSDF.from_trimesh(box)(local), rtol=0, atol=1e-8)
    assert (d < 0).sum() > 50


def test_unsigned_option(synth, tmp_path, monkeypatch):
    import boundary_learn.sampling.jsdf as jsdf
    from boundary_learn.dataset.store import load_dataset
    from boundary_learn.geometry import MeshSDF

    monkeypatch.setattr(jsdf, "_WARNED", set())
    assert jsdf.jsdf_geometry_notes(synth, signed=False) == []
    cfg = jsdf.JsdfSamplerConfig(configs=4, points_per_config=300, configs_per_shard=2, seed=4,
                                 unsigned=True)
    assert cfg.to_dict()["unsigned"] is True
    assert "unsigned" not in jsdf.JsdfSamplerConfig().to_dict()  # old manifests stay valid
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        jsdf.sample_jsdf(synth, cfg, tmp_path / "u")
    assert not [w for w in rec if "convex hull" in str(w.message)]
    ds = load_dataset(tmp_path / "u")
    assert ds.manifest["config"]["sampler"]["unsigned"] is True
    assert "unsigned" in ds.manifest["fields"][2]["unit"]
    d = np.asarray(ds.distances)
    assert d.min() >= 0.0
    # l3: |d| to the open mesh itself (no hull)
    i = ds.link_names.index("l3")
    q, p = np.asarray(ds.q), np.asarray(ds.points)
    t = synth.fk(q, ["l3"])[:, 0]
    local = np.einsum("bji,bj->bi", t[:, :3, :3], p - t[:, :3, 3])
    np.testing.assert_allclose(
        d[:, i], MeshSDF.from_trimesh(synth.geometry["l3"].pieces[0], signed=False)(local),
        atol=1e-12)


# ---------------------------------------------------------------- (c) fixed, touching link
def test_fixed_touching_link_disabled(synth):
    from boundary_learn.intake.pairs import always_colliding_pairs
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    assert synth.rigid_body_of("tool") == "l3"
    why = synth.auto_disabled_pairs[("l3", "tool")]
    assert "rigidly attached to l3" in why and synth.disabled_pairs[("l3", "tool")] == "Always"
    assert ("l3", "tool") not in synth.allowed_pairs
    raw = RobotModel(dataclasses.replace(synth.spec, auto_disable=False))
    q = synth.sample_uniform(np.random.default_rng(3), 300)
    assert SelfCollisionLabeler(raw, "mesh").collided(q).all()  # the pair alone: 100 %
    frac = SelfCollisionLabeler(synth, "mesh").collided(q).mean()
    assert 0.0 < frac < 0.5
    assert always_colliding_pairs(synth) == {}


# ---------------------------------------------------------------- mesh cache for MuJoCo
def test_mujoco_mesh_conversion_is_cached(synth, arm_dir, tmp_path, monkeypatch):
    pytest.importorskip("mujoco")
    import boundary_learn.simulation.mjcf as mjcf
    from boundary_learn.robot.assets import sha256_file

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    calls: list[Path] = []
    real = mjcf._convert_mesh

    def spy(src: Path, dst: Path) -> None:
        calls.append(src)
        real(src, dst)

    monkeypatch.setattr(mjcf, "_convert_mesh", spy)
    folder = tmp_path / "cache" / "boundary_learn" / "meshes"
    assert mjcf.mesh_cache_dir() == folder
    xml1 = mjcf.build_mjcf(synth)
    assert calls == [arm_dir / "l1.dae"]  # the .stl meshes are used as they are
    cached = folder / f"{sha256_file(arm_dir / 'l1.dae')}-v1.stl"
    assert cached.is_file() and str(cached) in xml1
    stamp = cached.stat().st_mtime_ns
    xml2 = mjcf.build_mjcf(synth)
    assert calls == [arm_dir / "l1.dae"] and xml2 == xml1  # second build: no conversion
    assert cached.stat().st_mtime_ns == stamp
    conv = trimesh.load(cached, force="mesh")
    np.testing.assert_allclose(conv.bounds, synth.geometry["l1"].mesh.bounds, atol=1e-6)


def test_mesh_cache_folder_not_writable(arm_dir, tmp_path):
    from boundary_learn.errors import RobotModelError
    from boundary_learn.simulation.mjcf import mujoco_mesh_file

    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(RobotModelError, match="cannot create the mesh cache folder"):
        mujoco_mesh_file(arm_dir / "l1.dae", cache_dir=blocker / "sub")
    assert mujoco_mesh_file(arm_dir / "open1.stl", cache_dir=blocker) == arm_dir / "open1.stl"


# ---------------------------------------------------------------- the Kinova, from its URDF
# (about 5 s: eleven .dae meshes read and repaired, Pinocchio, MuJoCo)
def test_kinova_smoke(tmp_path, monkeypatch):
    mujoco = pytest.importorskip("mujoco")
    pytest.importorskip("pinocchio")
    import boundary_learn.sampling.jsdf as jsdf
    from boundary_learn.control.state import PinocchioDynamics
    from boundary_learn.robot.assets import example_robot_data_root
    from boundary_learn.simulation.plant import MuJoCoPlant

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    k = RobotModel.from_urdf(
        example_robot_data_root() / "robots/kinova_description/robots/kinova.urdf")
    cont = [0, 3, 5]  # joints 1, 4, 6 are continuous
    np.testing.assert_allclose(k.lower[cont], -np.pi)
    np.testing.assert_allclose(k.upper[cont], np.pi)
    # .dae meshes: all repaired on load but the non-manifold hand, which JSDF replaces
    open_links = [n for n, g in k.geometry.items() if not all(p.is_watertight for p in g.pieces)]
    assert open_links == ["j2s6s200_link_6"]
    notes = jsdf.jsdf_geometry_notes(k)
    assert len(notes) == 1 and "j2s6s200_link_6" in notes[0] and "hand_2finger.dae" in notes[0]
    # fixed-joint fingers touching the hand, and joint rings touching in every configuration
    for pair in [("j2s6s200_link_6", "j2s6s200_link_finger_1"),
                 ("j2s6s200_link_finger_1", "j2s6s200_link_finger_tip_1"),
                 ("j2s6s200_link_1", "j2s6s200_link_2"), ("j2s6s200_link_2", "j2s6s200_link_3")]:
        assert pair in k.auto_disabled_pairs and pair not in k.allowed_pairs
    # Pinocchio (nq = 9, nv = 6) and MuJoCo (hinges without range) on the same q
    dyn = PinocchioDynamics.from_robot(k)
    plant = MuJoCoPlant(k)
    assert dyn.model.nq == 9 and dyn.n == 6
    assert [bool(plant.model.jnt_limited[i]) for i in cont] == [False] * 3
    q = np.array([2.5, 2.0, 1.5, -3.0, 3.0, 4.0])
    st = dyn.compute(q, np.zeros(6))
    plant.reset(q)
    ee = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, k.end_effector)
    np.testing.assert_allclose(st.x, k.fk(q, [k.end_effector])[0][:3, 3], atol=1e-12)
    np.testing.assert_allclose(plant.data.xpos[ee], st.x, atol=1e-12)
    np.testing.assert_allclose(plant.mass_matrix(), st.H, rtol=1e-5, atol=1e-7)

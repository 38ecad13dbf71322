"""Exact signed distance to triangle meshes (boundary_learn.geometry.mesh_sdf).

References: trimesh (``proximity.signed_distance``, positive inside, and the brute-force
``proximity.closest_point_naive``) and python-fcl (mesh BVH vs a tiny sphere, unsigned). All
random inputs are seeded.
"""

from __future__ import annotations

import fcl
import numpy as np
import pytest
import trimesh

from boundary_learn.errors import BoundaryLearnError
from boundary_learn.geometry import (
    MeshNotWatertightError,
    MeshSDF,
    signed_distance,
    signed_distance_problem,
)
from boundary_learn.geometry._bench import panda_link_mesh_path, realistic_points

TOL = 1e-6  # m, agreement required with the independent implementations
EXACT = 1e-12  # m, "exactly on the surface"


def _meshes() -> dict[str, trimesh.Trimesh]:
    torus = trimesh.creation.torus(
        major_radius=0.1, minor_radius=0.03, major_sections=24, minor_sections=12
    )
    return {
        "icosphere": trimesh.creation.icosphere(subdivisions=2, radius=0.1),
        "box": trimesh.creation.box(extents=[0.2, 0.1, 0.05]),
        "torus": torus,  # non-convex, genus 1
    }


MESHES = _meshes()


def _points_on_edges(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator) -> np.ndarray:
    e = mesh.edges_unique[rng.integers(len(mesh.edges_unique), size=n)]
    t = rng.random((n, 1))
    return (1 - t) * mesh.vertices[e[:, 0]] + t * mesh.vertices[e[:, 1]]


def _mixed_points(mesh: trimesh.Trimesh, rng: np.random.Generator, n: int = 300) -> dict:
    """Named point sets: on faces, on edges, on vertices, inside, near, around, far."""
    surf, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 31)))
    lo, hi = mesh.bounds
    box = rng.uniform(lo, hi, size=(20 * n, 3))
    inside = box[mesh.contains(box)][:n]
    offset = rng.normal(size=(n, 3))
    offset *= rng.uniform(0.0, 0.01, size=(n, 1)) / np.linalg.norm(offset, axis=1, keepdims=True)
    return {
        "faces": surf,
        "edges": _points_on_edges(mesh, n, rng),
        "vertices": mesh.vertices[rng.choice(len(mesh.vertices), size=min(n, len(mesh.vertices)))],
        "inside": inside,
        "near": surf + offset,
        "around": rng.uniform(lo - 0.1, hi + 0.1, size=(n, 3)),
        "far": rng.uniform(-1.0, 1.0, size=(n, 3)),
    }


def _winding_number(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number (Jacobson et al. 2013): sum of the signed solid angles of the
    faces seen from each point (Van Oosterom-Strackee formula) / 4π; 1 inside, 0 outside."""
    tri = mesh.triangles[None] - points[:, None, None, :]  # (N, F, 3, 3)
    a, b, c = tri[:, :, 0], tri[:, :, 1], tri[:, :, 2]
    la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
    det = np.einsum("nfk,nfk->nf", a, np.cross(b, c))
    dot = lambda u, v: np.einsum("nfk,nfk->nf", u, v)  # noqa: E731
    den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
    return np.arctan2(det, den).sum(axis=1) / (2 * np.pi)


def _l_shape() -> trimesh.Trimesh:
    """An L-shaped prism: non-convex with a reflex (concave) edge."""
    from shapely.geometry import Polygon

    outline = Polygon([(0, 0), (0.2, 0), (0.2, 0.05), (0.05, 0.05), (0.05, 0.15), (0, 0.15)])
    return trimesh.creation.extrude_polygon(outline, 0.04)


def _fcl_unsigned(mesh: trimesh.Trimesh, points: np.ndarray, radius: float) -> np.ndarray:
    """Distance from each point to the surface via python-fcl: mesh BVH vs a sphere of ``radius``
    (returns d - radius for points farther than ``radius``)."""
    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.vertices), len(mesh.faces))
    bvh.addSubModel(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces))
    bvh.endModel()
    obj = fcl.CollisionObject(bvh, fcl.Transform())
    probe = fcl.CollisionObject(fcl.Sphere(radius), fcl.Transform())
    req = fcl.DistanceRequest()
    out = np.empty(len(points))
    for i, p in enumerate(points):
        probe.setTranslation(p)
        out[i] = fcl.distance(obj, probe, req, fcl.DistanceResult())
    return out + radius


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(20240611)
    return {name: (m, MeshSDF.from_trimesh(m), _mixed_points(m, rng)) for name, m in MESHES.items()}


@pytest.mark.parametrize("name", list(MESHES))
def test_matches_trimesh_and_fcl(cases, name):
    mesh, sdf, groups = cases[name]
    pts = np.concatenate(list(groups.values()))
    d, q, face = sdf.closest(pts)

    # Unsigned: trimesh brute force over all triangles.
    _, naive, _ = trimesh.proximity.closest_point_naive(mesh, pts)
    assert np.max(np.abs(np.abs(d) - naive)) <= 1e-9

    # Signed: trimesh.proximity.signed_distance is positive inside. Its closest_point, when the
    # two best candidate faces have squared distances within tol.merge (1e-8 m²), keeps the one
    # whose normal faces the point, i.e. possibly the farther one (up to 1e-8 / (2 d) too far,
    # ~1e-5 m at d = 0.3 mm). Those points are compared with its brute force instead; we are
    # never farther than trimesh anywhere.
    tm = trimesh.proximity.signed_distance(mesh, pts)
    assert np.all(np.abs(d) <= np.abs(tm) + 1e-12)
    tie = np.abs(tm) ** 2 - naive**2 > 0.0
    tie &= np.abs(tm) ** 2 - naive**2 <= trimesh.tol.merge
    assert tie.sum() <= 0.01 * len(pts)
    assert np.max(np.abs(d + tm)[~tie]) <= TOL
    assert np.max(np.abs(d + np.sign(tm) * naive)) <= TOL
    clear = np.abs(d) > 1e-6  # trimesh's ray-cast sign is arbitrary on the surface
    assert np.array_equal(np.sign(d[clear]), -np.sign(tm[clear]))

    # Unsigned: python-fcl, for points farther than its probe sphere.
    r = 1e-6
    far = np.abs(d) > 10 * r
    fd = _fcl_unsigned(mesh, pts[far], r)
    assert np.max(np.abs(np.abs(d[far]) - fd)) <= TOL

    # Closest point lies on the reported face and realises the distance.
    np.testing.assert_allclose(np.linalg.norm(pts - q, axis=1), np.abs(d), atol=1e-12)
    tri = mesh.triangles[face]
    bary = trimesh.triangles.points_to_barycentric(tri, q)
    assert bary.min() >= -1e-9
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-9)

    # Points on faces / edges / vertices are at distance 0.
    for g in ("faces", "edges", "vertices"):
        assert np.max(np.abs(sdf(groups[g]))) < EXACT, g
    assert np.all(sdf(groups["inside"]) < 0)
    assert np.all(sdf(groups["far"][np.linalg.norm(groups["far"], axis=1) > 0.5]) > 0)


def test_analytic_box():
    """Box of half extents h: inside d = -min(h - |p|); outside d = |max(|p| - h, 0)|."""
    h = np.array([0.1, 0.05, 0.025])
    sdf = MeshSDF.from_trimesh(trimesh.creation.box(extents=2 * h))
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.4, 0.4, size=(20000, 3))
    p[:5000] *= 0.05  # many deep-inside points
    qd = np.abs(p) - h
    inside = (qd < 0).all(axis=1)
    expected = np.where(inside, qd.max(axis=1), np.linalg.norm(np.maximum(qd, 0.0), axis=1))
    np.testing.assert_allclose(sdf(p), expected, rtol=0, atol=1e-15)


def test_torus_sign_non_convex():
    R, r = 0.1, 0.03
    torus = MESHES["torus"]
    sdf = MeshSDF.from_trimesh(torus)
    rng = np.random.default_rng(2)
    # In the hole (inside the convex hull, outside the solid): positive, about R - r from centre.
    hole = np.c_[rng.uniform(-0.03, 0.03, (500, 2)), rng.uniform(-0.02, 0.02, 500)]
    hole = hole[np.linalg.norm(hole[:, :2], axis=1) < 0.03]
    d_hole = sdf(hole)
    assert np.all(d_hole > 0)
    assert abs(sdf([0.0, 0.0, 0.0]) - (R - r)) < 2e-3  # polygonal torus: within facet error
    # Inside the tube: negative. Between the rings above the hole: positive.
    ang = rng.uniform(0, 2 * np.pi, 300)
    rad = R + rng.uniform(-0.5 * r, 0.5 * r, 300)
    tube = np.c_[rad * np.cos(ang), rad * np.sin(ang), rng.uniform(-0.3 * r, 0.3 * r, 300)]
    assert np.all(sdf(tube) < 0)
    assert np.all(sdf(np.c_[np.zeros((5, 2)), np.linspace(-0.05, 0.05, 5)]) > 0)
    np.testing.assert_array_equal(np.sign(sdf(tube)), -np.sign(torus.nearest.signed_distance(tube)))


@pytest.mark.parametrize("name", ["torus", "l_shape"])
def test_sign_next_to_edges_and_vertices(name):
    """Pseudo-normal sign vs the generalised winding number for points displaced from vertices
    and edges (convex and reflex ones) by 1e-3 ... 1e-9 m in random directions."""
    mesh = _l_shape() if name == "l_shape" else MESHES["torus"]
    sdf = MeshSDF.from_trimesh(mesh)
    rng = np.random.default_rng(8)
    corners = mesh.vertices[rng.integers(len(mesh.vertices), size=300)]
    base = np.concatenate([corners, _points_on_edges(mesh, 300, rng)])
    direction = rng.normal(size=base.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    for eps in (1e-3, 1e-5, 1e-7, 1e-9):
        p = base + eps * direction
        d = sdf(p)
        w = _winding_number(mesh, p)
        assert np.all(np.abs(w - np.round(w)) < 1e-6)  # the reference itself is unambiguous
        np.testing.assert_array_equal(d < 0, w > 0.5, err_msg=f"eps={eps}")
        assert np.all(np.abs(d) <= eps * (1 + 1e-6))


def test_far_points_exact():
    """Far points (float32 pruning slack must stay conservative): 1 m ... 1 km away."""
    mesh = MESHES["torus"]
    sdf = MeshSDF.from_trimesh(mesh)
    rng = np.random.default_rng(9)
    direction = rng.normal(size=(600, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    p = direction * np.repeat([1.0, 10.0, 1000.0], 200)[:, None] + rng.normal(0, 0.05, (600, 3))
    _, naive, _ = trimesh.proximity.closest_point_naive(mesh, p)
    np.testing.assert_allclose(sdf(p), naive, rtol=1e-12)


def test_batched_equals_per_point_and_threads(cases):
    _, sdf, groups = cases["torus"]
    pts = np.concatenate(list(groups.values()))
    batched = sdf(pts)
    looped = np.array([sdf(p) for p in pts])
    np.testing.assert_array_equal(batched, looped)
    big = np.random.default_rng(3).uniform(-0.2, 0.2, size=(40_000, 3))
    one = MeshSDF.from_trimesh(MESHES["torus"], n_threads=1)
    two = MeshSDF.from_trimesh(MESHES["torus"], n_threads=2)
    np.testing.assert_array_equal(one(big), two(big))
    _, q, f = two.closest(big)
    _, q1, f1 = one.closest(big)
    np.testing.assert_array_equal(q, q1)
    np.testing.assert_array_equal(f, f1)


def test_many_ties_split_path_and_pickle(monkeypatch):
    """Points at the centre of a sphere tie with every face: the chunk-splitting path (forced by
    a tiny frontier limit) gives the same exact answers; the object pickles (for workers)."""
    import pickle

    from boundary_learn.geometry import mesh_sdf

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    rng = np.random.default_rng(10)
    p = np.concatenate([np.zeros((50, 3)), rng.uniform(-0.2, 0.2, (500, 3))])
    sdf = MeshSDF.from_trimesh(mesh)
    expected = sdf(p)
    monkeypatch.setattr(mesh_sdf, "_MAX_FRONTIER", 64)
    np.testing.assert_array_equal(sdf(p), expected)
    _, naive, _ = trimesh.proximity.closest_point_naive(mesh, p)
    assert np.max(np.abs(np.abs(expected) - naive)) <= 1e-12
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(sdf))(p), expected)


def test_shapes_and_scalars(cases):
    _, sdf, _ = cases["icosphere"]
    assert isinstance(sdf([0.0, 0.0, 0.0]), float)
    assert sdf([0.0, 0.0, 0.0]) < -0.09
    d, q, f = sdf.closest([0.3, 0.0, 0.0])
    assert np.shape(d) == () and q.shape == (3,) and np.shape(f) == ()
    out = sdf(np.empty((0, 3)))
    assert out.shape == (0,) and out.dtype == np.float64
    d, q, f = sdf.closest(np.zeros((0, 3)))
    assert d.shape == (0,) and q.shape == (0, 3) and f.shape == (0,)
    assert sdf(np.zeros((4, 3), dtype=np.float32)).dtype == np.float64
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        sdf(np.zeros((4, 2)))


def test_rigid_transform_invariance():
    rng = np.random.default_rng(4)
    mesh = MESHES["torus"]
    T = trimesh.transformations.random_rotation_matrix(rng.random(3))
    T[:3, 3] = rng.uniform(-1, 1, 3)
    posed = mesh.copy()
    posed.apply_transform(T)
    p = np.concatenate([rng.uniform(-0.2, 0.2, (2000, 3)), _points_on_edges(mesh, 200, rng)])
    Tp = p @ T[:3, :3].T + T[:3, 3]
    d0 = MeshSDF.from_trimesh(mesh)(p)
    d1 = MeshSDF.from_trimesh(posed)(Tp)
    np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-12)


def test_not_watertight_errors_and_unsigned_mode():
    sphere = MESHES["icosphere"]
    open_mesh = trimesh.Trimesh(sphere.vertices, sphere.faces[1:], process=False)
    with pytest.raises(MeshNotWatertightError, match="signed=False") as e:
        MeshSDF.from_trimesh(open_mesh)
    assert "only one face" in str(e.value)
    assert isinstance(e.value, ValueError) and isinstance(e.value, BoundaryLearnError)

    flipped_one = sphere.faces.copy()
    flipped_one[0] = flipped_one[0, ::-1]
    with pytest.raises(MeshNotWatertightError, match="inconsistent orientation"):
        MeshSDF(sphere.vertices, flipped_one)

    unsigned = MeshSDF.from_trimesh(open_mesh, signed=False)
    p = np.random.default_rng(5).uniform(-0.2, 0.2, size=(3000, 3))
    d = unsigned(p)
    assert np.all(d >= 0)
    _, naive, _ = trimesh.proximity.closest_point_naive(open_mesh, p)
    assert np.max(np.abs(d - naive)) <= 1e-9
    # Unsigned mode of a closed mesh is |signed|.
    full = MeshSDF.from_trimesh(sphere)
    np.testing.assert_array_equal(MeshSDF.from_trimesh(sphere, signed=False)(p), np.abs(full(p)))


def test_signed_distance_problem_matches_the_constructor():
    """``signed_distance_problem`` says, without building anything, why ``signed=True`` would be
    refused (one line, no repair hint), and None exactly when the constructor accepts."""
    sphere = MESHES["icosphere"]
    assert signed_distance_problem(sphere.vertices, sphere.faces) is None
    open_mesh = trimesh.Trimesh(sphere.vertices, sphere.faces[1:], process=False)
    why = signed_distance_problem(open_mesh.vertices, open_mesh.faces)
    assert why is not None and "only one face" in why and "signed=False" not in why
    flipped_one = sphere.faces.copy()
    flipped_one[0] = flipped_one[0, ::-1]
    assert "inconsistent orientation" in signed_distance_problem(sphere.vertices, flipped_one)
    sliver = np.vstack([sphere.faces, [[0, 0, 1]]])
    assert "degenerate" in signed_distance_problem(sphere.vertices, sliver)
    for faces in (open_mesh.faces, flipped_one, sliver):
        with pytest.raises(ValueError):
            MeshSDF(sphere.vertices, faces)
    assert "not a triangle mesh" in signed_distance_problem(np.zeros((3, 2)), [[0, 1, 2]])


def test_input_validation():
    sdf = MeshSDF.from_trimesh(MESHES["box"])
    bad = np.zeros((10, 3))
    bad[[2, 7], 1] = [np.nan, np.inf]
    with pytest.raises(ValueError, match="2 of 10 point rows"):
        sdf(bad)
    v, f = MESHES["box"].vertices, MESHES["box"].faces
    with pytest.raises(ValueError, match="face indices"):
        MeshSDF(v, f + 100)
    v_nan = v.copy()
    v_nan[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        MeshSDF(v_nan, f)
    degenerate = np.vstack([f, [[0, 0, 1]]])
    with pytest.raises(ValueError, match="degenerate"):
        MeshSDF(v, degenerate, signed=False)


def test_inside_out_mesh_is_flipped():
    box = MESHES["box"]
    p = np.random.default_rng(6).uniform(-0.2, 0.2, size=(2000, 3))
    inverted = MeshSDF(box.vertices, box.faces[:, ::-1])
    assert inverted.flipped
    np.testing.assert_array_equal(inverted(p), MeshSDF.from_trimesh(box)(p))


def test_signed_distance_function():
    ico = MESHES["icosphere"]
    p = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    np.testing.assert_array_equal(
        signed_distance(ico.vertices, ico.faces, p), MeshSDF.from_trimesh(ico)(p)
    )


def test_panda_link_mesh():
    path = panda_link_mesh_path("link1")
    if path is None:
        pytest.skip("example-robot-data not installed")
    mesh = trimesh.load(path, force="mesh")
    sdf = MeshSDF.from_trimesh(mesh)
    pts = realistic_points(sdf, 4000, seed=7)
    d = sdf(pts)
    _, naive, _ = trimesh.proximity.closest_point_naive(mesh, pts)
    assert np.max(np.abs(np.abs(d) - naive)) <= 1e-9
    clear = np.abs(d) > 1e-6
    assert np.array_equal(np.sign(d[clear]), np.where(mesh.contains(pts[clear]), -1.0, 1.0))

"""Self-collision labels: exactness against Pinocchio/coal, pinned configurations, pre-filter."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PANDA_COLLIDING, PANDA_FREE

from boundary_learn.robot.pinocchio_model import (
    build_pinocchio,
    pinocchio_collided,
    pinocchio_collided_parallel,
    pinocchio_min_distance,
)
from boundary_learn.sampling.labeler import SelfCollisionLabeler


@pytest.fixture(scope="module")
def q5000(panda):
    return panda.sample_uniform(np.random.default_rng(2024), 5000)


@pytest.fixture(scope="module")
def mesh_labeler(panda):
    return SelfCollisionLabeler(panda, "mesh")


@pytest.fixture(scope="module")
def convex_labeler(panda):
    return SelfCollisionLabeler(panda, "convex")


def test_mesh_labels_equal_coal_bvh(panda, q5000, mesh_labeler):
    ours = mesh_labeler.collided(q5000)
    ref = pinocchio_collided(build_pinocchio(panda), q5000)
    assert 0.02 < ours.mean() < 0.06  # ~3.8-4 % of uniform Panda configurations collide
    assert (ours == ref).mean() == 1.0  # same geometry type: 100 %


def test_convex_labels_and_signed_distances_vs_coal(panda, q5000, convex_labeler, mesh_labeler):
    prc = build_pinocchio(panda, convex=True)
    ours = convex_labeler.collided(q5000)
    assert (ours == pinocchio_collided(prc, q5000)).mean() == 1.0
    # Convex hulls vs meshes: effectively convex links, labels agree on >= 99.9 %.
    assert (ours == mesh_labeler.collided(q5000)).mean() >= 0.999
    q = q5000[:2000]
    d_ours = convex_labeler.min_distance(q)
    d_ref = pinocchio_min_distance(prc, q)
    # where the hulls touch but the meshes are apart our distance is the (positive) mesh
    # distance, not the hull depth coal reports: its sign follows the mesh label
    hit = mesh_labeler.collided(q)
    hull_only = (d_ref <= 0) & ~hit
    assert np.all(d_ours[hull_only] > 0) and hull_only.mean() < 0.01
    assert np.all((d_ours > 0) == ~hit)
    # penetrating rows: the depth of the pairs whose meshes intersect (coal: of every pair
    # whose hulls do), so never deeper than coal's
    assert np.all(d_ours[d_ref <= 0] >= d_ref[d_ref <= 0] - 1e-4)
    err = np.abs(d_ours - d_ref)[d_ref > 0]
    # python-fcl's GJK (libccd) occasionally stops early; measured: >= 99.9 % within 1e-4 m,
    # worst case ~0.6 mm on far (> 10 cm) pairs. Penetrating rows carry depths (negative).
    assert (err <= 1e-4).mean() >= 0.999
    assert err.max() < 1e-3
    assert ((d_ours < 0) == convex_labeler.collided(q)).mean() >= 0.999
    assert d_ours.min() < -0.01  # penetration depth, not a clamped 0


def test_parallel_coal_matches_sequential(panda, q5000):
    pr = build_pinocchio(panda)
    np.testing.assert_array_equal(
        pinocchio_collided_parallel(pr, q5000[:500]), pinocchio_collided(pr, q5000[:500])
    )


@pytest.mark.parametrize("pair", list(PANDA_COLLIDING))
def test_known_colliding_configurations(pair, mesh_labeler, convex_labeler):
    q = np.array(PANDA_COLLIDING[pair])[None]
    assert mesh_labeler.collided(q)[0]
    hit = mesh_labeler.collided_pairs(q)[0]
    assert pair in {mesh_labeler.pairs[i] for i in np.flatnonzero(hit)}
    d, _pair = convex_labeler.min_distance(q, return_pair=True)
    assert d[0] < -0.005


def test_known_free_configurations(mesh_labeler, convex_labeler):
    q = np.array(PANDA_FREE)
    assert not mesh_labeler.collided(q).any()
    d = convex_labeler.min_distance(q)
    assert np.all(d > 0.05)


def test_prefilter_changes_nothing(panda, q5000):
    q = q5000[:1500]
    a = SelfCollisionLabeler(panda, "mesh", prefilter=True)
    b = SelfCollisionLabeler(panda, "mesh", prefilter=False)
    np.testing.assert_array_equal(a.collided_pairs(q), b.collided_pairs(q))
    np.testing.assert_array_equal(a.collided(q), b.collided(q))
    assert a.stats["pair_checks"] < 0.1 * b.stats["pair_checks"]
    ca = SelfCollisionLabeler(panda, "convex", prefilter=True)
    cb = SelfCollisionLabeler(panda, "convex", prefilter=False)
    np.testing.assert_allclose(ca.min_distance(q[:300]), cb.min_distance(q[:300]), atol=1e-12)


def test_min_distance_equals_min_of_pair_distances(panda, q5000, convex_labeler):
    q = q5000[:200]
    np.testing.assert_allclose(
        convex_labeler.min_distance(q), convex_labeler.pair_distances(q).min(axis=1), atol=1e-12
    )


def test_collided_any_equals_pairs_any(q5000, mesh_labeler):
    q = q5000[:1000]
    np.testing.assert_array_equal(mesh_labeler.collided(q), mesh_labeler.collided_pairs(q).any(1))


def test_distance_needs_convex(mesh_labeler):
    with pytest.raises(ValueError, match="convex"):
        mesh_labeler.min_distance(np.zeros((1, 7)))

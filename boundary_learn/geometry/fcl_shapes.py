"""python-fcl geometry built from trimesh meshes (BVH over triangles; convex hulls)."""

from __future__ import annotations

import warnings

import fcl
import numpy as np
import trimesh


def fcl_bvh(mesh: trimesh.Trimesh) -> fcl.BVHModel:
    """FCL BVH model of a triangle mesh (link frame)."""
    m = fcl.BVHModel()
    m.beginModel(len(mesh.vertices), len(mesh.faces))
    m.addSubModel(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces))
    m.endModel()
    return m


def fcl_convex(mesh: trimesh.Trimesh) -> fcl.Convex:
    """FCL convex polytope of a mesh's convex hull (link frame)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # trimesh: 0/0 mass of a flat hull
        hull = mesh.convex_hull
    faces = np.hstack([np.full((len(hull.faces), 1), 3), hull.faces]).ravel()
    return fcl.Convex(np.asarray(hull.vertices, dtype=np.float64), len(hull.faces), faces)

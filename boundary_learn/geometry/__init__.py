"""Exact geometry queries on triangle meshes (numpy + scipy only at import)."""

from boundary_learn.geometry._bench import benchmark_mesh_sdf
from boundary_learn.geometry.mesh_sdf import (
    MeshNotWatertightError,
    MeshSDF,
    signed_distance,
    signed_distance_problem,
)

__all__ = [
    "MeshNotWatertightError",
    "MeshSDF",
    "benchmark_mesh_sdf",
    "signed_distance",
    "signed_distance_problem",
]

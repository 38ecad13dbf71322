"""Certification of learned self-collision boundaries on their level sets (numpy + python-fcl).

* :func:`sample_level_set` — points of {Γ = L} inside the joint limits (Newton projection of
  uniform seeds along ∇Γ, plus tangent random walks that spread the sample along the set).
* :func:`label_exact` — exact labels: mesh-BVH collision and convex signed distance (m).
* :func:`certify` — colliding count (Clopper–Pearson bound) and true-distance percentiles on the
  level set, the certified margin ε* (smallest level with zero colliding points among N samples
  of its level set), and accuracy on independent data; :func:`write_certification` stores it in
  the model file's metadata.
"""

from boundary_learn.certify.certify import (
    Certification,
    LevelStats,
    certify,
    model_digest,
    near_boundary_set,
    write_certification,
)
from boundary_learn.certify.labels import ExactLabeler, ExactLabels, as_labeler, label_exact
from boundary_learn.certify.levelset import (
    LevelSetSample,
    coverage,
    project,
    sample_level_set,
    value_and_gradient,
)
from boundary_learn.certify.stats import (
    clopper_pearson_lower,
    clopper_pearson_upper,
    distance_percentiles,
)

__all__ = [
    "Certification",
    "ExactLabeler",
    "ExactLabels",
    "LevelSetSample",
    "LevelStats",
    "as_labeler",
    "certify",
    "clopper_pearson_lower",
    "clopper_pearson_upper",
    "coverage",
    "distance_percentiles",
    "label_exact",
    "model_digest",
    "near_boundary_set",
    "project",
    "sample_level_set",
    "value_and_gradient",
    "write_certification",
]

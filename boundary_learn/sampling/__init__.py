"""Sampling and exact labelling of configurations (self-collision; JSDF point distances)."""

from boundary_learn.sampling.labeler import SelfCollisionLabeler
from boundary_learn.sampling.self_collision import (
    SelfCollisionSamplerConfig,
    sample_self_collision,
    summarize,
)

__all__ = [
    "SelfCollisionLabeler",
    "SelfCollisionSamplerConfig",
    "sample_self_collision",
    "summarize",
]

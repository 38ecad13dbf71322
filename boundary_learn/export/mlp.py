"""Tanh-MLP weights and closed-form evaluation — the names kept from before the core moved.

The math lives in :mod:`boundary_learn.export.tanh_core` (one core for every Tanh-MLP value,
gradient, Hessian and directional curvature in the package); this module re-exports it under
its historical import path (``from boundary_learn.export.mlp import MLPWeights, ...``).
"""

from __future__ import annotations

from boundary_learn.export.tanh_core import (
    DirectionalMLP,
    MLPWeights,
    StackedDirectionalMLP,
    StackedMLP,
    forward_directional,
    mlp_directional,
    mlp_evaluate,
    mlp_evaluate_single,
    mlp_value,
    mlp_value_grad,
    stacked_evaluate,
)

__all__ = [
    "DirectionalMLP",
    "MLPWeights",
    "StackedDirectionalMLP",
    "StackedMLP",
    "forward_directional",
    "mlp_directional",
    "mlp_evaluate",
    "mlp_evaluate_single",
    "mlp_value",
    "mlp_value_grad",
    "stacked_evaluate",
]

"""What the controller consumes from a learned (or analytic) boundary model.

Two structural interfaces (:class:`typing.Protocol`), matching the torch-free evaluators that
``boundary_learn.load_model`` returns. Anything with these attributes and methods works: a trained
model file, an analytic stand-in (:mod:`boundary_learn.control.analytic`), or a user's own code.

Units: q in rad (or m for prismatic joints), points x in metres, JSDF distances in metres. The SCA
value Γ(q) is unit-free (a classifier margin; positive = collision-free); the exponential CBF is
homogeneous in h, so the gains k₁, k₂ do not depend on the scale of Γ, only the margin ε does.

Optional fast path: an exponential CBF needs only q̇ᵀ∇²Γ q̇, not the whole Hessian. An evaluator
that also has ``evaluate_directional`` — ``(q, dq) -> (Γ, ∇Γ, q̇ᵀ∇²Γq̇)`` for SCA,
``(q, dq, x) -> (Γ, ∂Γ/∂q, q̇ᵀ∂²Γ/∂q²q̇)`` per link for JSDF — is called through it by the
barriers (the exported models have it: second-order forward mode, the same numbers without the
n×n Hessians); otherwise ``evaluate`` is used and the curvature is formed from its Hessian.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["JSDFEvaluator", "SCAEvaluator"]


@runtime_checkable
class SCAEvaluator(Protocol):
    """Self-collision boundary Γ(q): positive in the collision-free set, C² in q.

    ``evaluate(q)`` with q of shape (n,) returns ``(v, g, H)``: v a float, g = ∇Γ (n,),
    H = ∇²Γ (n, n). With Q of shape (B, n) it returns arrays (B,), (B, n), (B, n, n).
    """

    @property
    def joint_names(self) -> tuple[str, ...] | list[str]: ...

    @property
    def n_joints(self) -> int: ...

    def evaluate(self, q: np.ndarray) -> tuple[np.ndarray | float, np.ndarray, np.ndarray]: ...


@runtime_checkable
class JSDFEvaluator(Protocol):
    """Joint-space signed distance Γᵢ(q, x) (m) from point x to link i, for every link.

    ``evaluate(q, x)`` with q (n,), x (3,) returns ``(v, g, H)``: v (L,), g = ∂v/∂q (L, n),
    H = ∂²v/∂q² (L, n, n). Batched: Q (B, n), X (B, 3) → (B, L), (B, L, n), (B, L, n, n).
    ``link_names`` names the L outputs, in order.
    """

    @property
    def link_names(self) -> tuple[str, ...] | list[str]: ...

    def evaluate(
        self, q: np.ndarray, x: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

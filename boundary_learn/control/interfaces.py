"""What the controller consumes from a learned (or analytic) boundary model.

Structural interfaces (:class:`typing.Protocol`), matching the torch-free evaluators that
``boundary_learn.load_model`` returns. Anything with these attributes and methods works: a trained
model file, an analytic stand-in (:mod:`boundary_learn.control.analytic`), or a user's own code.

Units: q in rad (or m for prismatic joints), points x in metres, JSDF distances in metres. The SCA
value Γ(q) is unit-free (a classifier margin; positive = collision-free) or in metres (distance
form); the exponential CBF is homogeneous in h, so the gains k₁, k₂ do not depend on the scale of
Γ, only the margin ε does.

An exponential CBF needs only the curvature q̇ᵀ∇²Γ q̇ along the current joint velocity, not the
whole Hessian, so the full protocols (:class:`SCAEvaluator`, :class:`JSDFEvaluator`) include
``evaluate_directional``:

* SCA:  ``(q, dq) -> (Γ, ∇Γ (n,), q̇ᵀ∇²Γq̇)``;
* JSDF: ``(q, dq, x) -> (Γ (L,), ∂Γ/∂q (L, n), q̇ᵀ∂²Γ/∂q²q̇ (L,))`` for x (3,), and
  ``(K, L), (K, L, n), (K, L)`` for K points x (K, 3).

The exported models compute it by second-order forward mode (the same numbers without the n×n
Hessians). A back-end that only has ``evaluate`` (value, gradient, Hessian) —
:class:`SCAHessianEvaluator` / :class:`JSDFHessianEvaluator` — is wrapped by
:func:`directional_from_hessian`, which forms q̇ᵀ(∇²Γ)q̇ from its Hessian; :func:`as_directional`
wraps only when needed, and is what the collision barriers call. An evaluator's
``evaluate_directional`` may take ``checked=False`` (skip its input validation for a trusted
state's float64 arrays); the barriers pass it when the signature has it
(:func:`~boundary_learn.control.constraints.base.takes_checked`).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "HessianDirectional",
    "JSDFEvaluator",
    "JSDFHessianEvaluator",
    "SCAEvaluator",
    "SCAHessianEvaluator",
    "as_directional",
    "directional_from_hessian",
]


@runtime_checkable
class SCAHessianEvaluator(Protocol):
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
class SCAEvaluator(SCAHessianEvaluator, Protocol):
    """:class:`SCAHessianEvaluator` plus ``evaluate_directional(q, dq) -> (Γ, ∇Γ, q̇ᵀ∇²Γq̇)``
    (q, dq of shape (n,); Γ and the curvature floats)."""

    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray
    ) -> tuple[float, np.ndarray, float]: ...


@runtime_checkable
class JSDFHessianEvaluator(Protocol):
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


@runtime_checkable
class JSDFEvaluator(JSDFHessianEvaluator, Protocol):
    """:class:`JSDFHessianEvaluator` plus ``evaluate_directional(q, dq, x)``: one q (n,) and q̇ (n,),
    x (3,) → (L,), (L, n), (L,); x (K, 3) → (K, L), (K, L, n), (K, L)."""

    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray, x: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class HessianDirectional:
    """``evaluate_directional`` for a back-end that only has ``evaluate`` (value, gradient,
    Hessian): c = q̇ᵀ(∇²Γ)q̇ from the full Hessian. Every other attribute (``joint_names``,
    ``link_names``, ``margin``, …) is the wrapped evaluator's. Made by
    :func:`directional_from_hessian`."""

    def __init__(self, inner: Any) -> None:
        if not callable(getattr(inner, "evaluate", None)):
            from boundary_learn.errors import ConfigError

            raise ConfigError(f"{type(inner).__name__} has no evaluate(...) method; an SCA or "
                              "JSDF evaluator must return (value, gradient, Hessian)")
        self.inner = inner
        self._jsdf = hasattr(inner, "link_names")

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not yet set (e.g. during unpickling)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def evaluate(self, *args: Any) -> Any:
        return self.inner.evaluate(*args)

    def evaluate_directional(self, q: np.ndarray, dq: np.ndarray, x: np.ndarray | None = None,
                             *, checked: bool = True) -> tuple[Any, np.ndarray, Any]:
        """SCA: (q, dq) → (Γ, ∇Γ, q̇ᵀ∇²Γq̇); JSDF: (q, dq, x) with x (3,) or (K, 3) (see the
        protocols). ``checked`` is accepted for the protocol (the inner ``evaluate`` validates)."""
        q = np.asarray(q, dtype=np.float64)
        dq = np.asarray(dq, dtype=np.float64)
        if not self._jsdf:
            if x is not None:
                raise TypeError("an SCA evaluator's evaluate_directional takes (q, dq)")
            v, g, H = self.inner.evaluate(q)
            g = np.asarray(g, dtype=np.float64)
            return float(v), g, float(dq @ (np.asarray(H, dtype=np.float64) @ dq))
        if x is None:
            raise TypeError("a JSDF evaluator's evaluate_directional takes (q, dq, x)")
        xa = np.asarray(x, dtype=np.float64)
        if xa.ndim == 1:
            v, g, H = self.inner.evaluate(q, xa)
        else:
            k = xa.shape[0]
            v, g, H = self.inner.evaluate(np.broadcast_to(q, (k, q.shape[0])), xa)
        H = np.asarray(H, dtype=np.float64)
        return (np.asarray(v, dtype=np.float64), np.asarray(g, dtype=np.float64),
                (H @ dq) @ dq)


def directional_from_hessian(evaluator: Any) -> HessianDirectional:
    """Wrap ``evaluator`` so that ``evaluate_directional`` is formed from its ``evaluate``
    Hessian (even when it has its own: e.g. to time or check the full-Hessian path)."""
    return HessianDirectional(evaluator)


def as_directional(evaluator: Any) -> Any:
    """``evaluator`` itself when it has ``evaluate_directional``, else
    :func:`directional_from_hessian` of it: the one place that decides how the curvature
    q̇ᵀ∇²Γq̇ of a back-end is computed."""
    if callable(getattr(evaluator, "evaluate_directional", None)):
        return evaluator
    return directional_from_hessian(evaluator)

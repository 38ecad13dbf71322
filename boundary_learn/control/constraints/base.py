"""Exponential control barrier functions of relative degree 2, as linear rows in τ.

For a barrier h(q) (safe set h ≥ 0) of a plant H(q)q̈ + nle = τ + τ_ext, the exponential CBF
condition (paper eq. 13; Nguyen & Sreenath 2016)

    ḧ ≥ −k₁h − k₂ḣ,    ḣ = ∇h·q̇,    ḧ = ∇h·q̈ + q̇ᵀ∇²h q̇,    q̈ = H⁻¹(τ − nle + τ_ext)

is affine in τ. With a = ∇h (one row per barrier component) and M = aH⁻¹ it reads

    M τ ≥ β + M(nle − τ_ext),       β = −k₁h − k₂ a q̇ − q̇ᵀ∇²h q̇,

which :meth:`Barrier.compute_qp_inequalities` returns in the QP form ``G τ ≤ h`` with
G = −M and h = −β − M(nle − τ_ext) (h here is the QP's right-hand side, not the barrier value,
which is in ``Constraint.barrier``). A *soft* barrier's rows get one slack each in the R-CBF-QP:
G τ − δ ≤ h, δ ≥ 0, with penalty weight ``slack_weight``·δ². A subclass only implements
:meth:`Barrier.evaluate`: the values h, the gradients ∇h and the curvature q̇ᵀ∇²h q̇.
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from boundary_learn.control.state import RobotState

__all__ = ["Barrier", "BarrierValue", "Constraint", "ecbf_rows", "takes_checked"]


def takes_checked(fn: Callable[..., Any] | None) -> bool:
    """Whether an evaluator method accepts ``checked=False`` (skip its own input validation when
    the caller passes a validated, trusted state's float64 arrays)."""
    if fn is None:
        return False
    try:
        return "checked" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


@dataclass(slots=True)
class BarrierValue:
    """h (m,), ∇h (m, n) and q̇ᵀ∇²h q̇ (m,) of m barrier components at one state (h's units)."""

    h: np.ndarray
    grad: np.ndarray
    curvature: np.ndarray


@dataclass(slots=True)
class Constraint:
    """QP rows ``G τ ≤ h`` (soft: ``G τ − δ ≤ h``, δ ≥ 0) produced by one barrier.

    Attributes:
        name: the barrier's name (unique within a controller).
        G: (m, n) rows in τ (units of h·s²/(kg·m²)·…, i.e. of ḧ per N·m).
        h: (m,) right-hand sides (units of ḧ).
        soft: True if each row has its own slack.
        barrier: (m,) barrier values h(q) (≥ 0 inside the safe set).
        hdot: (m,) ḣ = ∇h·q̇.
        slack_weight: (m,) penalty of each slack (soft only), else None.
        row_names: (m,) a label per row.
    """

    name: str
    G: np.ndarray
    h: np.ndarray
    soft: bool
    barrier: np.ndarray
    hdot: np.ndarray
    slack_weight: np.ndarray | None
    row_names: tuple[str, ...]

    @property
    def n_rows(self) -> int:
        return int(self.h.shape[0])


def ecbf_rows(
    grad: np.ndarray,
    h: np.ndarray,
    curvature: np.ndarray,
    k1: float | np.ndarray,
    k2: float | np.ndarray,
    state: RobotState,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECBF rows for m barrier components: returns (G (m, n), h_qp (m,), ḣ (m,)) with
    G = −∇h H⁻¹ and h_qp = k₁h + k₂ḣ + q̇ᵀ∇²h q̇ − ∇h H⁻¹(nle − τ_ext), so that
    G τ ≤ h_qp  ⇔  ḧ ≥ −k₁h − k₂ḣ. k₁, k₂ may be scalars or per-row arrays.

    The only implementation of the transform: :meth:`Barrier.compute_qp_inequalities` calls it
    per barrier, :meth:`~boundary_learn.control.qp.RCBFQP.assemble` once on every barrier's
    stacked values (per-row gains), so both give the same numbers. The returned arrays are new
    (G, h_qp may be modified by the caller)."""
    hdot = grad @ state.dq
    G = grad @ state.mass_inverse  # M = ∇h H⁻¹ for now; negated in place below
    rhs = k1 * h
    rhs += k2 * hdot
    rhs += curvature
    rhs -= G @ state.bias
    np.negative(G, out=G)
    return G, rhs, hdot


def symmetric_joint_rows(
    limit: np.ndarray | Sequence[float], margin: float, joint_names: Sequence[str] | None,
    what: str, suffix: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
    """The ±eⱼ rows of a per-joint symmetric bound |zⱼ| ≤ margin·limitⱼ (z = q̇ or q̈).

    Returns (limit (n,) validated copy, gradients (2n, n) = [−I; I], bounds (2n,) with ``inf``
    limits replaced by 1e6) and the row names ``"<joint>:+<suffix>"``, ``"<joint>:-<suffix>"``.
    ``what`` names the quantity in the error for a bad ``limit`` or ``margin``.
    """
    lim = np.asarray(limit, dtype=np.float64).copy()
    if lim.ndim != 1 or np.any(~(lim > 0)):
        raise ValueError(f"{what} must be an (n,) vector of positive limits, got {limit}")
    if not 0.0 < margin <= 1.0:
        raise ValueError(f"margin must be in (0, 1], got {margin}")
    n = lim.shape[0]
    bound = np.where(np.isfinite(lim), margin * lim, 1e6)
    names = list(joint_names) if joint_names is not None else [f"q{j}" for j in range(n)]
    rows = tuple(f"{j}:+{suffix}" for j in names) + tuple(f"{j}:-{suffix}" for j in names)
    return lim, np.vstack((-np.eye(n), np.eye(n))), np.concatenate((bound, bound)), rows


class Barrier(ABC):
    """A (vector of) relative-degree-2 barrier(s) h(q) with ECBF gains k₁ (s⁻²), k₂ (s⁻¹).

    A registered constraint type (:mod:`~boundary_learn.control.constraints.registry`) also has
    a ``from_config(config, context)`` classmethod that builds it from its config dataclass.

    A barrier of relative degree 1 (``relative_degree = 1``: τ already appears in ḣ, e.g. a
    joint-velocity limit) uses the same rows with k₂ = 0: ``evaluate`` then returns as ``grad``
    the coefficient a of q̈ in ḣ = a·q̈ + b and as ``curvature`` the q̈-free part b, and the row is
    ḣ ≥ −k₁h.

    Args:
        name: unique name (diagnostics key).
        k1, k2: exponential-CBF gains; k₁ = p₁p₂, k₂ = p₁ + p₂ for poles −p₁, −p₂
            (relative degree 1: k₁ = k, k₂ = 0).
        soft: whether the R-CBF-QP may relax these rows (with slacks) or must keep them (hard).
        slack_weight: penalty of each slack (soft only): a scalar or one value per row.
        relax_weight: penalty of each row's slack at fallback level 1 (hard rows only; None:
            the controller's ``hard_relax_weight``). Sets the order in which hard rows give way.
    """

    relative_degree: int = 2

    def __init__(
        self,
        name: str,
        k1: float,
        k2: float,
        *,
        soft: bool = False,
        slack_weight: float | np.ndarray | None = None,
        relax_weight: float | None = None,
    ) -> None:
        ok = k1 > 0 and (k2 > 0 if self.relative_degree == 2 else k2 == 0)
        if not ok:
            raise ValueError(f"{name}: ECBF gains must be positive (k2 = 0 for relative degree "
                             f"1), got k1={k1}, k2={k2}")
        if relax_weight is not None and not relax_weight > 0:
            raise ValueError(f"{name}: relax_weight must be > 0, got {relax_weight}")
        self.relax_weight = None if relax_weight is None else float(relax_weight)
        self.name = name
        self.k1 = float(k1)
        self.k2 = float(k2)
        self.soft = bool(soft)
        if soft and slack_weight is None:
            raise ValueError(f"{name}: a soft barrier needs a slack weight")
        self._slack_weight = None if slack_weight is None else np.asarray(slack_weight, float)

    @property
    @abstractmethod
    def row_names(self) -> tuple[str, ...]:
        """One label per barrier component (the number of QP rows)."""

    @property
    def n_rows(self) -> int:
        return len(self.row_names)

    def slack_weights(self) -> np.ndarray | None:
        """(m,) slack penalties (soft barriers), else None."""
        if not self.soft or self._slack_weight is None:
            return None
        w = self._slack_weight
        if w.shape != (self.n_rows,):
            w = self._slack_weight = np.broadcast_to(w, (self.n_rows,)).astype(float)
        return w

    def slack_groups(self, n_rows: int) -> np.ndarray | None:
        """Soft barriers: (n_rows,) group index of each row's slack, or None (one slack per row).
        Rows of one group share a slack variable; use it only for rows that cannot be violated
        at the same time (e.g. the upper and lower bound of one joint), where it is the same
        QP with fewer variables."""
        return None

    @abstractmethod
    def evaluate(self, state: RobotState) -> BarrierValue:
        """h(q), ∇h(q) and q̇ᵀ∇²h(q)q̇ at ``state``."""

    def reset(self) -> None:
        """Forget any state kept between control steps (called by
        :meth:`~boundary_learn.control.qp.RCBFQP.reset` between runs). Stateless barriers need
        nothing; e.g. the time-difference curvature of C4 overrides it."""
        return None

    def compute_qp_inequalities(self, state: RobotState) -> Constraint:
        """The ECBF rows ``G τ ≤ h`` at ``state`` (see the module docstring)."""
        bv = self.evaluate(state)
        G, rhs, hdot = ecbf_rows(bv.grad, bv.h, bv.curvature, self.k1, self.k2, state)
        return Constraint(
            name=self.name,
            G=G,
            h=rhs,
            soft=self.soft,
            barrier=bv.h,
            hdot=hdot,
            slack_weight=self.slack_weights(),
            row_names=self.row_names,
        )

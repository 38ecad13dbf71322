"""C3 — external-collision avoidance for sphere obstacles (soft; paper eq. 19).

For every obstacle k (centre c_k in m, radius r_k in m) and every considered link i,

    h_ik(q) = Γ_JSDF,i(q, c_k) − r_k − ε,   ∇h = ∂Γ_i/∂q,   q̇ᵀ∇²h q̇ = q̇ᵀ(∂²Γ_i/∂q²)q̇,

from a :class:`~boundary_learn.control.interfaces.JSDFEvaluator` (distance from a point to each
link) through its ``evaluate_directional(q, dq, x)`` — the curvature without the per-link n×n
Hessians; a back-end with only ``evaluate`` is adapted from its Hessians
(:func:`~boundary_learn.control.interfaces.as_directional`). Obstacles are static (ċ = 0). Each
(obstacle, link) row has its own slack with weight Π_i (with one obstacle this is exactly
δ_ECA ∈ ℝ^{n_L} of paper eq. 24). Rows are obstacle-major.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue, takes_checked
from boundary_learn.control.constraints.registry import (
    ConstraintConfig,
    ConstraintContext,
    param,
    register_constraint,
)
from boundary_learn.control.interfaces import JSDFEvaluator, JSDFHessianEvaluator, as_directional
from boundary_learn.control.state import RobotState

__all__ = ["ExternalCollisionBarrier", "ExternalCollisionConfig", "SphereObstacle"]

SphereObstacle = tuple[Sequence[float] | np.ndarray, float]


@dataclass(frozen=True)
class ExternalCollisionConfig(ConstraintConfig):
    """C3 external collision with spheres (soft): h = Γ_JSDF,i(q, c) − r − ε per (obstacle,
    link); the obstacles and links come from the context."""

    controller_fields: ClassVar[Mapping[str, str]] = {
        "k1": "k1_eca", "k2": "k2_eca", "eps": "eps_eca", "slack_weight": "eca_weight"}
    k1: float = param(100.0, "s⁻²", "ECBF gain on h", "positive")
    k2: float = param(20.0, "s⁻¹", "ECBF gain on ḣ", "positive")
    eps: float = param(0.02, "m", "clearance margin ε beyond the obstacle's radius")
    slack_weight: float | tuple[float, ...] = param(
        1e4, "N²/(m/s²)²", "Π: slack penalty, scalar or one per considered link", "positive")


@register_constraint("external_collision", ExternalCollisionConfig)
class ExternalCollisionBarrier(Barrier):
    """Keep every considered link at least r + ε from every sphere obstacle (soft).

    Args:
        jsdf: the JSDF evaluator.
        obstacles: sequence of (centre (3,), radius) in m; can be replaced with
            :meth:`set_obstacles` (the QP re-sizes itself when the count changes).
        links: names of the links to constrain (default: all of ``jsdf.link_names``).
        eps: margin ε (m).
        k1, k2: ECBF gains.
        slack_weight: Π, a scalar or one value per considered link.
    """

    def __init__(
        self,
        jsdf: JSDFEvaluator | JSDFHessianEvaluator,
        obstacles: Sequence[SphereObstacle] = (),
        *,
        links: Sequence[str] | None = None,
        eps: float = 0.02,
        k1: float = 100.0,
        k2: float = 20.0,
        slack_weight: float | Sequence[float] = 1e4,
        name: str = "external_collision",
    ) -> None:
        all_links = tuple(jsdf.link_names)
        chosen = tuple(all_links if links is None else links)
        missing = [n for n in chosen if n not in all_links]
        if missing:
            raise ValueError(f"links {missing} not in the JSDF model's links {all_links}")
        w = np.broadcast_to(np.asarray(slack_weight, dtype=float), (len(chosen),)).copy()
        super().__init__(name, k1, k2, soft=True, slack_weight=w)
        self.jsdf = jsdf
        self.links = chosen
        self._idx = np.array([all_links.index(n) for n in chosen], dtype=np.intp)
        self._all = len(chosen) == len(all_links) and bool(
            np.all(self._idx == np.arange(len(all_links)))
        )
        self._link_weight = w
        self.eps = float(eps)
        self._directional = as_directional(jsdf).evaluate_directional
        self._unchecked = takes_checked(self._directional)
        self.set_obstacles(obstacles)

    @classmethod
    def from_config(cls, config: ExternalCollisionConfig,
                    ctx: ConstraintContext) -> ExternalCollisionBarrier:
        """C3 on the context's JSDF evaluator, ``obstacles`` and ``eca_links``."""
        return cls(ctx.require("external_collision", "jsdf", "a JSDF evaluator"),
                   ctx.obstacles, links=ctx.eca_links, eps=config.eps, k1=config.k1,
                   k2=config.k2, slack_weight=config.slack_weight)

    def set_obstacles(self, obstacles: Sequence[SphereObstacle]) -> None:
        """Replace the obstacle list: (centre (3,), radius) pairs in m."""
        c = np.array([np.asarray(o[0], dtype=float) for o in obstacles]).reshape(-1, 3)
        r = np.array([float(o[1]) for o in obstacles], dtype=float)
        if not (np.isfinite(c).all() and np.isfinite(r).all()) or np.any(r < 0):
            raise ValueError("obstacle centres must be finite and radii >= 0")
        self.centres = c
        self.radii = r
        k = len(r)
        self._rows = tuple(f"obstacle{j}:{ln}" for j in range(k) for ln in self.links)
        self._offset = np.repeat(r + self.eps, len(self.links))
        self._slack_weight = np.tile(self._link_weight, k)

    @property
    def row_names(self) -> tuple[str, ...]:
        return self._rows

    def evaluate(self, state: RobotState) -> BarrierValue:
        q, dq = state.q, state.dq
        k, n = len(self.radii), q.shape[0]
        if k == 0:
            return BarrierValue(np.zeros(0), np.zeros((0, n)), np.zeros(0))
        if self._unchecked and state.trusted:  # validated float64 q, q̇; centres (K, 3)
            v, g, c = self._directional(q, dq, self.centres, checked=False)
        else:
            v, g, c = self._directional(q, dq, self.centres[0] if k == 1 else self.centres)
        if not self._all:
            v, g, c = v[..., self._idx], g[..., self._idx, :], c[..., self._idx]
        return BarrierValue(np.ravel(v) - self._offset, np.reshape(g, (-1, n)), np.ravel(c))

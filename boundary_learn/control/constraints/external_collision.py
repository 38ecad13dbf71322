"""C3 — external-collision avoidance for sphere obstacles (soft; paper eq. 19).

For every obstacle k (centre c_k in m, radius r_k in m) and every considered link i,

    h_ik(q) = Γ_JSDF,i(q, c_k) − r_k − ε,   ∇h = ∂Γ_i/∂q,   q̇ᵀ∇²h q̇ = q̇ᵀ(∂²Γ_i/∂q²)q̇,

from a :class:`~boundary_learn.control.interfaces.JSDFEvaluator` (distance from a point to each
link). Obstacles are static (ċ = 0). Each (obstacle, link) row has its own slack with weight Π_i
(with one obstacle this is exactly δ_ECA ∈ ℝ^{n_L} of paper eq. 24). Rows are obstacle-major.
When the evaluator has ``evaluate_directional(q, dq, x)`` (the exported models do), the curvature
comes from it: the same q̇ᵀ∂²Γ/∂q²q̇ without forming the per-link n×n Hessians.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue, takes_checked
from boundary_learn.control.interfaces import JSDFEvaluator
from boundary_learn.control.state import RobotState

__all__ = ["ExternalCollisionBarrier", "SphereObstacle"]

SphereObstacle = tuple[Sequence[float] | np.ndarray, float]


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
        jsdf: JSDFEvaluator,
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
        self._directional = getattr(jsdf, "evaluate_directional", None)
        self._unchecked = takes_checked(self._directional)
        self.set_obstacles(obstacles)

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
        if self._directional is not None:
            if self._unchecked and state.trusted:  # validated float64 q, q̇; centres (K, 3)
                v, g, c = self._directional(q, dq, self.centres, checked=False)
            else:
                v, g, c = self._directional(q, dq, self.centres[0] if k == 1 else self.centres)
            if not self._all:
                v, g, c = v[..., self._idx], g[..., self._idx, :], c[..., self._idx]
            return BarrierValue(np.ravel(v) - self._offset, g.reshape(-1, n), np.ravel(c))
        if k == 1:
            v, g, H = self.jsdf.evaluate(q, self.centres[0])
        else:
            v, g, H = self.jsdf.evaluate(np.broadcast_to(q, (k, n)), self.centres)
            v = np.asarray(v).reshape(k, -1)
        if not self._all:
            v = np.asarray(v)[..., self._idx]
            g = np.asarray(g)[..., self._idx, :]
            H = np.asarray(H)[..., self._idx, :, :]
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        g = np.asarray(g, dtype=np.float64).reshape(-1, n)
        Hq = np.asarray(H, dtype=np.float64).reshape(-1, n, n) @ dq
        return BarrierValue(v - self._offset, g, Hq @ dq)

"""A speed-limited linear DS (conservative), used by the simulated scenarios.

The paper's f(x) = −K(x − x*) with K = 50 s⁻¹ asks for 20 m/s at 0.4 m from x*, which the
Panda's torque limits cannot follow: every step then saturates, the task law is never the passive
one, and hard ECBF rows become infeasible. The scenarios therefore cap the speed:

    f(x) = −K e                     for ‖e‖ ≤ v/K,
    f(x) = −v e/‖e‖                 otherwise,         e = x − x*,

which is still conservative, f = −∇P with the Huber potential
P = ½K‖e‖² (inner) and P = v‖e‖ − v²/(2K) (outer), C¹ — so the passivity argument is unchanged.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SaturatedLinearDS"]


class SaturatedLinearDS:
    """f(x) = −K(x − x*) with ‖f‖ ≤ ``max_speed`` (m/s); P in m²/s.

    Args:
        x_star: (3,) attractor (m). K: gain (s⁻¹). max_speed: v (m/s); ``inf`` = the plain
            linear DS.
    """

    def __init__(self, x_star: np.ndarray | list[float], K: float = 50.0,
                 max_speed: float = float("inf")) -> None:
        self.x_star = np.asarray(x_star, dtype=np.float64).copy()
        if not K > 0 or not max_speed > 0:
            raise ValueError("K and max_speed must be > 0")
        self.K = float(K)
        self.v = float(max_speed)
        self._r = self.v / self.K  # switch radius (m)

    def f(self, x: np.ndarray) -> np.ndarray:
        """Desired velocity (m/s)."""
        e = x - self.x_star
        n = float(np.linalg.norm(e))
        if n <= self._r:
            return -self.K * e
        return -self.v * e / n

    def potential(self, x: np.ndarray) -> float:
        """P(x) with f = −∇P (m²/s)."""
        n = float(np.linalg.norm(x - self.x_star))
        if n <= self._r:
            return 0.5 * self.K * n * n
        return self.v * n - 0.5 * self.v * self._r

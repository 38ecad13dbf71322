"""Generalized-momentum observer of the external (and unmodelled) joint torque.

The estimate a Franka itself provides (``tau_ext_hat_filtered``; De Luca & Mattone 2003,
Haddadin et al. 2017). With the generalized momentum p = H(q)q̇ and the model

    H q̈ + C q̇ + G = τ + τ_ext    ⇒    ṗ = τ + τ_ext + Cᵀq̇ − G     (Ḣ = C + Cᵀ),

the residual

    r(t) = K_O ( p(t) − p(0) − ∫₀ᵗ (τ + Cᵀq̇ − G + r) ds )

obeys ṙ = K_O (τ_ext − r): a first-order low-pass (time constant 1/K_O) of everything the
model does not explain — pushes, an unmodelled payload's weight, mass errors, friction. No
acceleration is measured. Discretised per control update (Δt since the previous one, τ the
command held over it) with Cᵀq̇ Δt = (Hₖ − Hₖ₋₁)q̇ₖ − (nleₖ₋₁ − Gₖ₋₁)Δt, so only H, nle = Cq̇ + G
and G of :class:`~boundary_learn.control.state.RobotState` are needed:

    Iₖ = Iₖ₋₁ + (τₖ₋₁ − nleₖ₋₁ + rₖ₋₁) Δt + (Hₖ − Hₖ₋₁) q̇ₖ,     rₖ = K_O (pₖ − p₀ − Iₖ).

Give the estimate to the controller as ``tau_ext`` of its state
(``dyn.compute(q, dq, tau_ext=observer.estimate)``): the ECBF rows and the braking torque then
predict q̈ with it. ``limit`` clips each component (N·m; the arm's torque limits by default in
the simulation) so that a noisy start cannot ask for more than the arm has.

The task law needs the quasi-static part too: an unmodelled payload or a 5 % mass error leaves
a gravity error whose nullspace component the passive law only damps, so the arm creeps along
its self-motion at ≈ |error|/d_N for ever (measured: 0.09 rad/s on joint 5 in a campaign
episode with a 3 % heavier plant — never settled). :meth:`gravity_correction` is −r̄, r̄ the
estimate low-passed with time constant ``static_s`` (0.2 s: slower than any push), to be added
to the state's G. When the push is measured (``tau_known``), r̂ holds no push and all of −r̄ is
model error; when it is not, only the nullspace part (I − JᵀJ⁺ᵀ)(−r̄) is corrected, so the
arm does not stiffen against a person pushing its end effector (J⁺ᵀ = (JJᵀ + μ²I)⁻¹J).
"""

from __future__ import annotations

import numpy as np

from boundary_learn.control.state import RobotState
from boundary_learn.errors import ConfigError

__all__ = ["MomentumObserver"]


class MomentumObserver:
    """Generalized-momentum observer (module docstring).

    Args:
        n: number of joints.
        gain: K_O (s⁻¹), the observer's bandwidth; > 0. 50 s⁻¹ (20-ms time constant) by
            default: fast against pushes, while velocity noise σ enters r as ≈ K_O·H·σ.
        limit: (n,) |r̂ᵢ| cap (N·m), or None.
        static_s: time constant (s) of the low-pass r̄ behind :meth:`gravity_correction`.
    """

    def __init__(self, n: int, gain: float = 50.0, limit: np.ndarray | None = None,
                 static_s: float = 0.2) -> None:
        if not (np.isfinite(gain) and gain > 0):
            raise ConfigError(f"observer gain K_O must be > 0 s⁻¹, got {gain!r}")
        if not (np.isfinite(static_s) and static_s > 0):
            raise ConfigError(f"observer static_s must be > 0 s, got {static_s!r}")
        self.n = int(n)
        self.gain = float(gain)
        self.static_s = float(static_s)
        self.limit = None if limit is None else np.asarray(limit, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next :meth:`update` starts a new integral (r = 0)."""
        self.estimate = np.zeros(self.n)
        self.static = np.zeros(self.n)  #: r̄, the low-passed estimate (N·m)
        self._p0: np.ndarray | None = None
        self._integral = np.zeros(self.n)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # H, nle of the last update

    def update(self, state: RobotState, tau_applied: np.ndarray | None, dt: float,
               tau_known: np.ndarray | None = None) -> np.ndarray:
        """Advance to ``state`` (measured q, q̇; the model's H, nle, G), ``tau_applied`` (N·m)
        having been held over the ``dt`` seconds since the previous update (ignored on the
        first). ``tau_known``: an external torque that is measured (e.g. JᵀF of a wrist
        force sensor, N·m), treated as an input like τ — r̂ then estimates only what remains
        (payload, model error, friction). Returns r̂ (n,) N·m, also kept as
        :attr:`estimate`."""
        p = state.H @ state.dq
        if self._p0 is None or self._prev is None or tau_applied is None:
            self._p0 = p.copy()
            self._integral[:] = 0.0
        else:
            H0, nle0 = self._prev
            u = np.asarray(tau_applied, dtype=float)
            if tau_known is not None:
                u = u + tau_known
            self._integral += ((u - nle0 + self.estimate) * dt
                               + (state.H - H0) @ state.dq)
            r = self.gain * (p - self._p0 - self._integral)
            if self.limit is not None:
                r = np.clip(r, -self.limit, self.limit)
            self.estimate = r
            self.static += min(1.0, dt / self.static_s) * (r - self.static)
        self._prev = (state.H.copy(), state.nle.copy())
        return self.estimate.copy()

    def gravity_correction(self, J: np.ndarray | None = None, mu: float = 1e-3) -> np.ndarray:
        """−r̄ (N·m), the torque to add to the model's G (module docstring); with the task
        Jacobian ``J`` (d × n) only its nullspace part (I − JᵀJ⁺ᵀ)(−r̄), J⁺ᵀ = (JJᵀ + μ²I)⁻¹J
        (μ in m)."""
        c = -self.static
        if J is None:
            return c
        jpt = np.linalg.solve(J @ J.T + mu * mu * np.eye(J.shape[0]), J)
        return np.asarray(c - J.T @ (jpt @ c))

"""Torque-rate limit |τₖ − τₖ₋₁| ≤ τ̇_max·Δt (N·m per control step): a box around the last command.

A Franka refuses (or rate-limits) torque commands that change faster than 1000 N·m/s per joint
(libfranka ``kMaxTorqueRate``), i.e. 1 N·m per 1-ms step. Because the bound is on τ alone it is a
box, and intersected with the actuator box τ⁻ ≤ τ ≤ τ⁺ it is again a box:

    max(τ⁻, τₖ₋₁ − Δ) ≤ τₖ ≤ min(τ⁺, τₖ₋₁ + Δ),      Δ = margin·τ̇_max·Δt.

The intersection is never empty when τₖ₋₁ is inside the actuator box (every command the
controller returns is), so the box is never relaxed: it is what the arm physically accepts.

Feasibility with the ECBF rows. The box bounds how fast the commanded joint acceleration can
change: |Δq̈| ≤ |H⁻¹|Δ per step. An ECBF row ḧ ≥ −k₁h − k₂ḣ whose demand jumps faster than that
cannot be met at once, and a pair of hard rows can become jointly infeasible inside the box.
The controller handles it in this order (see :mod:`boundary_learn.control.qp`):

1. gains: the ECBF poles (k₁ = p², k₂ = 2p) and the joint-velocity CBF gain are chosen so that
   the demanded torque changes slowly compared with Δ (a p = 10 s⁻¹ ECBF reacting to an approach
   at the velocity limits asks for ~ k₂·|∇h|·v̄ changes over ~1/p s, well inside 1 N·m/ms for the
   Panda's inertias); the velocity rows keep the approach speeds bounded so that braking distance
   stays within the barrier's reach;
2. when level 0 is infeasible anyway, level 1 relaxes the hard rows (velocity rows first, at a
   lower penalty, then position / self-collision) *inside this box* — so the fallback command can
   never jump (no bang-bang torques);
3. the last-resort braking command is clipped to this box too.

First step: with no previous command, τ₋₁ is the gravity torque G(q₀) (what a Franka holds in its
idle, gravity-compensated state).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from boundary_learn.control.constraints.registry import (
    ConstraintConfig,
    ConstraintContext,
    param,
    register_constraint,
)

__all__ = ["TorqueRateConfig", "TorqueRateLimit"]


@dataclass(frozen=True)
class TorqueRateConfig(ConstraintConfig):
    """The torque-rate box |τₖ − τₖ₋₁| ≤ margin·τ̇_max·Δt (never relaxed); τ̇_max is the
    context's ``torque_rate_limits``, Δt its ``dt``."""

    controller_fields: ClassVar[Mapping[str, str]] = {"margin": "torque_rate_margin"}
    margin: float = param(0.98, "1", "fraction of the arm's torque rate used", "fraction")


@register_constraint("torque_rate", TorqueRateConfig, kind="torque_box")
class TorqueRateLimit:
    """|τₖ,ⱼ − τₖ₋₁,ⱼ| ≤ margin·rateⱼ·Δt (never relaxed).

    Args:
        rate: (n,) torque-rate limits (N·m/s; N/s for prismatic joints); ``inf`` = unlimited.
        dt: control period Δt (s).
        margin: fraction of the rate used (0 < margin ≤ 1), headroom for round-off.
    """

    def __init__(self, rate: np.ndarray | Sequence[float], dt: float, *,
                 margin: float = 0.98) -> None:
        r = np.asarray(rate, dtype=np.float64).copy()
        if r.ndim != 1 or np.any(~(r > 0)):
            raise ValueError(f"torque-rate limits must be an (n,) vector > 0, got {rate}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if not 0.0 < margin <= 1.0:
            raise ValueError(f"margin must be in (0, 1], got {margin}")
        self.rate = r
        self.dt = float(dt)
        self.margin = float(margin)
        self.step_max = margin * r * dt  #: Δ (N·m per step); inf where unlimited

    @classmethod
    def from_config(cls, config: TorqueRateConfig, ctx: ConstraintContext) -> TorqueRateLimit:
        """The box on the context's ``torque_rate_limits`` (N·m/s) and control period."""
        rate = ctx.require("torque_rate", "torque_rate_limits", "torque-rate limits")
        return cls(np.asarray(rate, dtype=np.float64), ctx.dt, margin=config.margin)

    @property
    def n(self) -> int:
        return int(self.rate.shape[0])

    def box(self, tau_prev: np.ndarray, lower: np.ndarray,
            upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lb, ub) of τₖ: the actuator box [lower, upper] ∩ [τₖ₋₁ − Δ, τₖ₋₁ + Δ] (N·m).

        ``tau_prev`` is clipped into [lower, upper] first, so the result is never empty."""
        tp = np.minimum(np.maximum(tau_prev, lower), upper)
        return np.maximum(lower, tp - self.step_max), np.minimum(upper, tp + self.step_max)

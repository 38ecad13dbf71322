"""Every gain, margin and weight of the controller, in one documented dataclass.

The fields of the built-in constraints (``k1_jl``, ``eps_sca``, ``eca_weight``, …) are flat here
for the callers that ``dataclasses.replace`` them, as optional overrides: None (the default)
means the constraint's own config default (``JointLimitsConfig.k1``, …; each default is written
once, in its constraint's file), a value replaces it. Each constraint's config dataclass
(:mod:`boundary_learn.control.constraints.registry`) is built from them in one place,
:func:`~boundary_learn.control.constraints.registry.config_from_controller`
(:meth:`ControllerConfig.constraint_config`), which also checks them. A constraint
ControllerConfig does not know takes its config from ``build_controller(constraint_configs=...)``.

Units: SI throughout (m, rad, s, N, N·m). The exponential CBF of a constraint h(q) with relative
degree 2 is

    ḧ ≥ −k₁·h − k₂·ḣ,

i.e. the closed-loop "error" η = [h, ḣ] is kept above the trajectory of ÿ + k₂ẏ + k₁y = 0. Pick
k₁ = p₁p₂, k₂ = p₁ + p₂ with real poles −p₁, −p₂ < 0 (Nguyen & Sreenath 2016); the default
p₁ = p₂ = 10 s⁻¹ (critically damped, k₁ = 100 s⁻², k₂ = 20 s⁻¹). The condition is homogeneous in h,
so k₁, k₂ do not depend on the units of h; the margins ε do (they are in h's units).
A state is inside the ECBF's invariant set when h ≥ 0 and ḣ + p₁h ≥ 0.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

__all__ = ["ControllerConfig"]


@dataclass
class ControllerConfig:
    """Configuration of the passive DS law and the R-CBF-QP.

    Exponential-CBF gains (k₁ in s⁻², k₂ in s⁻¹) and margins, per constraint (each None by
    default: the constraint config's default, ``ConstraintConfig.describe()``; a value
    overrides it):

    Attributes:
        k1_jl, k2_jl, eps_jl: C1 joint limits, h± = ±(q± − q) − ε_jl; ε_jl in rad (m). Hard.
        k1_sca, k2_sca, eps_sca: C2 self-collision, h = Γ_SCA(q) − ε_sca (ε in Γ's units). Hard.
        sca_squash: s (Γ's units) of C2's squashed barrier s·tanh((Γ − ε)/s); 0 = off (see
            :mod:`~boundary_learn.control.constraints.self_collision`). The default 10 is for
            the shipped classifiers' logits (≈ 20 at the Panda's home pose); for a distance-form
            SCA in metres it changes nothing measurable (h ≪ s).
        k1_eca, k2_eca, eps_eca: C3 external collision, h = Γ_JSDF,i(q, c) − r − ε_eca (m). Soft.
            ``simulate`` (without an explicit config) adds the JSDF model's certified margin
            (its largest over-estimation of distance near the links, ``certify``) to the 2-cm
            clearance, so that the true clearance stays ≥ 2 cm wherever the certificate holds.
        k1_sa, k2_sa, eps_sa: C4 singularity, h = MI(q) − ε_sa, MI = √det(JJᵀ) in m³ for the
            3×n position Jacobian (Panda: ≈ 0.08 m³ at the home pose, → 0 at singularities). Soft.

    Limits of the real arm (values from the robot's profile, e.g. ``ArmLimits``; these fields
    only say how they are enforced):
        k_vel: gain k (s⁻¹) of the joint-velocity CBF ḣ ≥ −k·h, h = v̄ ∓ q̇ (relative degree 1);
            k·dt ≤ 1 keeps the discrete-time loop from overshooting the bound. Hard. 50 s⁻¹
            (k·dt = 0.05): under pushes, 20 s⁻¹ left too little room (q̈ ≤ k(v̄ − q̇)) and the
            rows became infeasible more often (31 vs 14 fallback steps in ``perturb``). This
            relies on the joint-acceleration rows: a bounded q̈ can be unwound inside the
            torque-rate box before q̇ reaches v̄. Without acceleration limits use ≈ 20 s⁻¹.
        velocity_margin: v̄ = velocity_margin·v_max (fraction), room for model error.
        velocity_relax_weight: level-1 penalty of the velocity rows' slacks (per (rad/s²)² of the
            normalised row): below ``hard_relax_weight``, so when hard rows cannot all hold a
            velocity row gives way before a joint-position or self-collision row.
        acceleration_margin: soft rows |q̈| ≤ acceleration_margin·a_max (fraction).
        acceleration_weight: slack penalty of those rows, per (rad/s²)².
        torque_rate_margin: the torque-rate box is |τₖ − τₖ₋₁| ≤ torque_rate_margin·τ̇_max·dt
            (fraction); never relaxed.

    Slack weights (the R-CBF-QP objective adds δᵀΠδ + π·δ_SA²):
        eca_weight: Π, per slack of C3 (scalar, or one value per link), in N² / (m/s²)² — one
            m/s² of violated ECBF acceleration costs as much as √Π N of task-force error.
        sa_weight: π for the C4 slack, N² / (m³/s²)².
        hard_relax_weight: penalty on the slacks of *hard* rows, used only by fallback level 1
            (hard rows are normalised to unit norm first, so this is per N·m of violation, squared).

    Passive DS law (Kronander–Billard):
        damping: (λ₁, λ₂, …, λ_d) eigenvalues of D = VΛVᵀ, N·s/m; λ₁ along f(x).
        null_damping: d_N, joint damping applied in the task's nullspace, N·m·s/rad.
        null_damping_rate: k_N (s⁻¹), mass-weighted nullspace damping −k_N(H − JᵀΛJ)q̇
            (q̈ = −k_N q̇ in the dynamically consistent nullspace; see
            :mod:`~boundary_learn.control.passive`); 0 = off.
        basis_min_speed: below this ‖f(x)‖ (m/s) the damping basis is frozen (last one kept).

    QP objective, over τ (N·m) and slacks δ:
        J(τ, δ) = w_task‖J⁺ᵀ(τ − τ_ref)‖² + w_joint‖τ − τ_ref‖² + δᵀΠδ + π·δ_SA².
        w_task: weight of the task-space force error (paper eq. 24); J⁺ᵀτ is the task force τ
            produces, and J⁺ᵀτ_ref = F + G_x, so this is the paper's ‖J⁺ᵀτ − F_c‖².
        w_joint: small joint-space term, in m⁻²·w_task units; makes the QP strictly convex (the
            task term has rank d < n) and steers the nullspace towards τ_ref (gravity + nullspace
            damping).
        pinv_damping: μ (m) in J⁺ᵀ = (JJᵀ + μ²I)⁻¹J, keeps it finite at singularities.

    Other:
        sa_curvature: how C4 gets q̇ᵀ∇²MI q̇ — ``"exact"`` from the closed-form second-order
            kinematics in :class:`~boundary_learn.control.state.RobotState` (``Jddot``), or
            ``"time_difference"`` (paper): (∇MI_t − ∇MI_{t−1})/Δt · q̇ with Δt = ``dt``.
        dt: control period (s); used by the time-difference curvature only.
        brake_gain: k_b (s⁻¹) of the last-resort braking torque τ = C q̇ + G − H·k_b·q̇, clipped to
            the torque limits (fallback level 2).
        fallback_dissipative: on a fallback step (levels 1 and 2) project the torque onto
            {τ : q̇ᵀ(τ − G) ≤ 0} inside the torque and rate box (the command then removes
            energy from the arm relative to gravity compensation; :meth:`RCBFQP.step`); when the
            box holds no such torque, the box's least-power vertex.
        passive_tol: |τ − τ_ref|∞ (N·m) below which a step counts as "passive" (τ = τ_ref).
        active_tol: a row counts as active when its residual is within this (normalised units).
        solver_primal_tol: primal feasibility tolerance handed to the QP back-end.
    """

    k1_jl: float | None = None
    k2_jl: float | None = None
    eps_jl: float | None = None
    k1_sca: float | None = None
    k2_sca: float | None = None
    eps_sca: float | None = None
    sca_squash: float | None = None
    k1_eca: float | None = None
    k2_eca: float | None = None
    eps_eca: float | None = None
    k1_sa: float | None = None
    k2_sa: float | None = None
    eps_sa: float | None = None
    k_vel: float | None = None
    velocity_margin: float | None = None
    velocity_relax_weight: float | None = None
    torque_rate_margin: float | None = None
    acceleration_margin: float | None = None
    acceleration_weight: float | None = None
    eca_weight: float | tuple[float, ...] | None = None
    sa_weight: float | None = None
    hard_relax_weight: float = 1e8
    damping: tuple[float, ...] = (80.0, 80.0, 80.0)
    null_damping: float = 2.0
    null_damping_rate: float = 0.0
    basis_min_speed: float = 1e-6
    objective: Literal["gauss", "task"] = "gauss"
    w_task: float = 1.0
    w_joint: float = 1e-2
    pinv_damping: float = 1e-3
    sa_curvature: Literal["exact", "time_difference"] | None = None
    dt: float = 1e-3
    brake_gain: float = 10.0
    fallback_dissipative: bool = True
    passive_tol: float = 1e-6
    active_tol: float = 1e-6
    solver_primal_tol: float = 1e-9

    def __post_init__(self) -> None:
        # the constraints' fields are checked by their own config dataclasses (one place:
        # ConstraintConfig.__post_init__), reported under the flat name, e.g. k1_jl
        from boundary_learn.control.constraints.registry import (
            CONSTRAINTS,
            config_from_controller,
        )

        for entry in CONSTRAINTS.values():
            if entry.config.controller_fields:
                config_from_controller(entry, self)
        if self.hard_relax_weight <= 0 or self.w_task < 0 or self.w_joint <= 0:
            raise ValueError("need hard_relax_weight > 0, w_task >= 0, w_joint > 0")
        if (any(lam < 0 for lam in self.damping) or self.null_damping < 0
                or self.null_damping_rate < 0):
            raise ValueError("damping eigenvalues, null_damping and null_damping_rate must be "
                             ">= 0")
        if self.objective not in ("gauss", "task"):
            raise ValueError(f"objective must be 'gauss' or 'task', got {self.objective!r}")
        if self.dt <= 0:
            raise ValueError("dt must be > 0")

    def constraint_config(self, name: str) -> Any:
        """The config of built-in constraint ``name`` this controller config stands for: the
        constraint's defaults with the flat fields that are set (not None) over them, checked
        (:func:`~boundary_learn.control.constraints.registry.config_from_controller`)."""
        from boundary_learn.control.constraints.registry import config_from_controller

        return config_from_controller(name, self)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

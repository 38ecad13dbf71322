"""The relaxed CBF-QP (R-CBF-QP, paper eq. 24), assembled in one place from the constraints.

Decision variables z = [τ (n, N·m); δ (one slack per soft row, or one per group of rows that
cannot be violated together, :meth:`Barrier.slack_groups`)]. Objective (strictly convex):

    J(τ, δ) = (τ − τ_ref)ᵀ Q (τ − τ_ref) + Σ_s Π_s δ_s²,

τ_ref = G + JᵀF + τ_null from :class:`~boundary_learn.control.passive.PassiveDSLaw`, and Q one of
(``ControllerConfig.objective``):

* ``"gauss"`` (default): Q = w_task·H⁻¹. (τ − τ_ref)ᵀH⁻¹(τ − τ_ref) = (q̈ − q̈_ref)ᵀH(q̈ − q̈_ref)
  is Gauss's "constraint" of the commanded motion: the QP changes the passive law's acceleration
  as little as possible in the kinetic-energy metric. Its KKT condition gives, for the active rows
  (G = −∇h H⁻¹), τ − τ_ref = Σ λᵢ ∇hᵢᵀ with λᵢ ≥ 0: every constraint reaction is along its own
  gradient ∇h, so its power q̇ᵀ(τ − τ_ref) = Σ λᵢ ḣᵢ is zero while the state slides on a surface
  (ḣ = 0) and negative while it approaches one (ḣ < 0). Constraints never inject energy into the
  motion along their surface, and the storage S = ½q̇ᵀHq̇ + λ₁P keeps decreasing there.
* ``"task"`` (the paper's): Q = w_task J⁺J⁺ᵀ + w_joint I, i.e. ‖J⁺ᵀτ − F_c‖² plus a small
  joint-space term (J⁺ᵀτ_ref = F + J⁺ᵀG = F_c; the task term has rank d = 3 < n = 7). Kept for
  comparison; see "chattering" below for why it is not the default.

Either way, when no constraint binds the unique minimiser is τ = τ_ref, δ = 0 — the controller is
exactly the passive law ("passive when feasible").

Constraints, and who gives way first when they conflict:

1. the box on τ, never relaxed: the actuator limits ∩ the torque-rate box
   |τₖ − τₖ₋₁| ≤ τ̇_max·Δt around the last command
   (:class:`~boundary_learn.control.constraints.torque_rate.TorqueRateLimit`; 1 N·m per 1-ms step
   on the Panda). It is what the arm physically accepts, and it is never empty (τₖ₋₁ is inside
   the actuator box), so every level below is feasible with respect to it;
2. hard rows, no slack at level 0: joint positions (C1), self-collision (C2) and joint
   velocities (first-order CBF, :mod:`~boundary_learn.control.constraints.joint_velocity`);
3. soft rows, one slack each: external collision (C3, Π), the joint-acceleration rows of the
   datasheet (:mod:`~boundary_learn.control.constraints.joint_acceleration`; a Franka does not stop
   on them in torque mode), manipulability (C4, π).

Hard rows are scaled to unit norm (same feasible set, better conditioning, a meaningful solver
tolerance). The ECBF rows stay reachable inside the rate box in normal operation because the
velocity rows bound how fast any barrier can be approached, the acceleration rows keep the light
distal joints from building up accelerations the rate box could not unwind, and C2 is squashed
(s·tanh((Γ − ε)/s)) so a classifier logit that is far above its margin but changing fast does
not ask for braking; the ECBF poles (p = 10 s⁻¹) then ask for torque changes well below
1 N·m/ms. What remains infeasible — mostly the first steps of a push that the rate limit cannot
counter at once (``perturb``: 3 of 10 000 steps) — is handled by the fallback:

0. the R-CBF-QP above;
1. a slack on every hard row too, penalised per row by its barrier's ``relax_weight``: the
   velocity rows (``velocity_relax_weight`` = 10⁶) give way before joint-position and
   self-collision rows (``hard_relax_weight`` = 10⁸), all far above Π, π; and the torque term
   pulls towards the braking torque τ_b = C q̇ + G − τ_ext − H·k_b·q̇ instead of τ_ref (stop
   tracking, brake as the constraints allow). Always feasible; inside the rate box, so a
   fallback command can never jump (no bang-bang torques);
2. if no back-end returns a finite solution: τ_b clipped to the box (torque limits ∩ rate box).

On every fallback step (``fallback_dissipative``, default on) the torque is then projected onto
{τ : q̇ᵀ(τ − G) ≤ 0} inside the same box (:func:`dissipative_projection`): the fallback command
never adds energy to the arm beyond gravity compensation (on the controller's model), so a push
the constraints cannot absorb is braked, not fed. When the box holds no such torque (the rate
box around τₖ₋₁ lies wholly on the positive side) the box's least-power vertex is used and the
step's ``dissipative`` diagnostic is False.

The returned τ is always finite and inside the box; NaN/inf or wrongly shaped state input raises
:class:`~boundary_learn.control.state.InvalidStateError` (a ``ValueError``).

Chattering along a constraint, and its fix (issue 11). With the ``"task"`` metric the full 10-s
``sca-jl`` run (attractor inside the body) never settled: it slid and bounced along the
self-collision surface with joint speeds up to 13.5 rad/s, h_SCA < 0 on 13.6 % of the steps, 45
level-1 fallback steps, a true self-collision (−0.02 cm) and a final error of 0.23 m. Measured
cause: the metric. Its nullspace part is weighted only by w_joint = 0.01, so a constraint's
reaction τ − τ_ref = Q⁻¹∇hᵀλ lies mostly in the task's nullspace, *not* along ∇h; on the surface
(ḣ = 0) it still does work q̇ᵀQ⁻¹∇hᵀλ ≠ 0, which fed a limit cycle (joints 1 and 5 swinging
±1 rad/s in antiphase at h_SCA ≈ 0 while the end effector circled x*; nullspace damping of 2
N·m·s/rad cannot absorb it). Capping speeds alone does not remove it: with the velocity rows and
the rate box but the "task" metric the arm still circled at up to 0.9·v_max and had not settled
after 10 s (final error 0.15 m); the DS cap and the ECBF gains were left unchanged. With the
Gauss metric the
reactions are workless along the surface: ``sca-jl`` settles on the boundary
(‖q̇‖ < 0.05 rad/s over the last second, h_SCA ≥ −4·10⁻⁵, true self distance ≥ 0.88 cm, no
fallback). The velocity rows cap the speeds (max |q̇ᵢ|/v_maxᵢ 0.48 instead of ≈ 6), the rate box
the torque rate (980 N·m/s instead of 10⁵), the acceleration rows the accelerations (0.90 of the
datasheet instead of 60×).

Settling in the randomized campaign (issue 11; seed 0, 48 episodes, λ = 20 N·s/m, DS capped at
0.5 m/s, C1–C4 on). With 5-s episodes only 7/48 settled (‖q̇‖ < 0.05 rad/s over the last
second). Measured causes, in order:

* not a plant/model mismatch: the generated MJCF has no armature, joint damping or friction and
  fixed fingers, and MuJoCo's gravity and mass matrix equal the Pinocchio model's to 1·10⁻⁴ N·m
  and 5·10⁻⁶ kg·m² — nothing holds the arm off rest;
* late arrival (44 of the 56 unsettled episodes among 0–64): the EE was still moving
  (> 2 cm/s) in the last second. Targets start ≈ 1 m away and the EE averages 0.2–0.35 m/s,
  much less while it slides along a sphere (C3), the manipulability floor (C4) or with a joint
  held at its limit (C1): there only the tangential part of the saturated 10-N DS force pulls.
  The Gauss reactions are along ∇h (workless on the surface), so this is a slow constrained
  descent of P, not a limit cycle;
* the other 12 had arrived, their nullspace motion not yet damped (Hᵢᵢ/d_N ≈ 1 s at the
  shoulder).

Controller changes tried and not kept (6 unsettled episodes, 8 11 13 19 26 50): d_N = 0
(5 s: closer to x* but final speeds up to 1.7 rad/s, none at rest); the dynamically consistent
nullspace damping k_N = 10 s⁻¹ with d_N = 0 (rerun for 12 s: 3 of 6 at rest, as with the
defaults — earlier in two, later in one, more acceleration steps in one; the creep along an
active constraint is not motion in the task's dynamically consistent nullspace). The fix is
the campaign's episode length: 10 s, pushes still over by 2.5 s (the same episodes), 36/48
settled (behind a sphere 16/17, workspace 15/17, inside the body 5/14), every other count
unchanged (0 collisions, penetrations, position/velocity/torque-rate violations; the same 10
fallback steps). 10 of the 12 still unsettled sit on the C4 floor (h_SA < 10⁻³ over the whole
last second, ≈ −4·10⁻⁵ in most) creeping at 0.06–0.52 rad/s; 8 of them have a target inside
the base column: the arm folds until MI = ε_SA, then slides along that level set towards the
constrained minimum of P, which takes longer than 10 s (open). The acceleration reflex steps are
unchanged (178 steps in 29 episodes, none in the push-free tail); 137 of them fall within 10 ms
after a push starts or ends (a 5–30 N step on the EE accelerates the wrist before any torque
inside the 1-N·m/ms rate box can answer), the rest in inspected episodes while braking for a
sphere (C3 is weighted above the acceleration rows on purpose).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from boundary_learn.control.config import ControllerConfig
from boundary_learn.control.constraints.base import Barrier, Constraint, ecbf_rows
from boundary_learn.control.constraints.torque_limits import TorqueLimits
from boundary_learn.control.constraints.torque_rate import TorqueRateLimit
from boundary_learn.control.diagnostics import StepDiagnostics
from boundary_learn.control.passive import PassiveCommand, PassiveDSLaw
from boundary_learn.control.qp_solvers import INF, QPResult, QPSolver, make_solver
from boundary_learn.control.state import InvalidStateError, RobotState

__all__ = ["RCBFQP", "QPProblem", "dissipative_projection"]


def dissipative_projection(tau: np.ndarray, dq: np.ndarray, g: np.ndarray, lo: np.ndarray,
                           hi: np.ndarray, weights: np.ndarray | None = None,
                           iterations: int = 60) -> tuple[np.ndarray, bool]:
    """The torque nearest to ``tau`` (N·m) in the box [lo, hi] with power q̇ᵀ(τ − g) ≤ 0, and
    whether one exists; "nearest" in the metric Σᵢ (τᵢ − tauᵢ)²/wᵢ (``weights`` w > 0; None,
    the controller's choice: Euclidean — measured on the heavier-plant probe of
    ``tools/robustness_probe.py``, w = diag H let the wrist overshoot its speed limit 3.1× vs
    1.5× Euclidean).

    The KKT point is τ(μ) = clip(τ − μ w⊙q̇, lo, hi) with the smallest μ ≥ 0 giving power ≤ 0;
    q̇ᵀτ(μ) is non-increasing in μ, so μ is found by bisection (``iterations`` halvings after
    doubling an upper bound). When even the box's least-power vertex (τᵢ = loᵢ where q̇ᵢ > 0,
    hiᵢ where q̇ᵢ < 0) has positive power, that vertex is returned with False.
    """
    target = float(dq @ g)
    step = dq if weights is None else weights * dq

    def power_at(mu: float) -> tuple[np.ndarray, float]:
        t = np.minimum(np.maximum(tau - mu * step, lo), hi)
        return t, float(dq @ t) - target

    t0, p0 = power_at(0.0)
    if p0 <= 0.0:
        return t0, True
    vertex = np.where(dq > 0, lo, np.where(dq < 0, hi, t0))
    if float(dq @ vertex) - target > 0.0:
        return vertex, False
    nrm = float(dq @ step)
    a, b = 0.0, p0 / nrm if nrm > 0 else 1.0
    while power_at(b)[1] > 0.0:
        b *= 2.0
    for _ in range(iterations):
        m = 0.5 * (a + b)
        if power_at(m)[1] > 0.0:
            a = m
        else:
            b = m
    return power_at(b)[0], True


@dataclass
class QPProblem:
    """The level-0 QP of one step, min ½zᵀPz + cᵀz s.t. A z ≤ b, lb ≤ z ≤ ub.

    ``P, c, A, b, lb, ub`` are views into the controller's preallocated buffers (valid until the
    next :meth:`RCBFQP.assemble`); ``constraints`` (built on first access) and ``command`` are this
    step's own arrays.

    Attributes:
        P, c, A, b, lb, ub: the QP data; z = [τ; δ].
        n: number of torques; n_soft: number of slack variables.
        slack_map: (soft rows, n_soft) which slack relaxes which soft row (an identity block
            per barrier, or one column per group for a barrier with ``slack_groups``).
        hard_rows, soft_rows: row index ranges of the hard and soft blocks of A.
        constraints: the constraint objects (hard first, then soft), in row order.
        slices: row slice of each constraint in A.
        command: the passive law's output (τ_ref, F, J⁺ᵀ, …).
        Q_tau: (n, n) the torque block of P/2: w_task·H⁻¹ (``"gauss"``; with w_task = 1 the
            state's own H⁻¹, read only) or w_task J⁺J⁺ᵀ + w_joint I (``"task"``).
        rows: this step's stacked, unscaled (G = −∇h H⁻¹, h_qp, h, ḣ) of all barriers (from
            :func:`~boundary_learn.control.constraints.base.ecbf_rows`);
            ``A[:, :n] = G·s`` and ``b = h_qp·s`` with the row scales s.
    """

    P: np.ndarray
    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    n: int
    n_soft: int
    hard_rows: slice
    soft_rows: slice
    slices: list[slice]
    command: PassiveCommand
    Q_tau: np.ndarray
    barriers: list[Barrier] = field(default_factory=list, repr=False)
    rows: tuple[np.ndarray, ...] = field(default=(), repr=False)  # G, h_qp, h, ḣ (stacked)
    slack_map: np.ndarray | None = field(default=None, repr=False)

    @cached_property
    def constraints(self) -> list[Constraint]:
        """Each barrier's rows as a :class:`Constraint` (hard first, then soft; row order)."""
        G, rhs, h, hdot = self.rows
        return [
            Constraint(b.name, G[sl], rhs[sl], b.soft, h[sl], hdot[sl], b.slack_weights(),
                       b.row_names)
            for b, sl in zip(self.barriers, self.slices, strict=True)
        ]


class _Layout:
    """Preallocated buffers for one set of barrier row counts."""

    def __init__(self, n: int, barriers: list[Barrier], counts: tuple[int, ...],
                 tl: TorqueLimits, hard_w: float) -> None:
        self.counts = counts
        hard = [c for b, c in zip(barriers, counts, strict=True) if not b.soft]
        mh = sum(hard)
        m = sum(counts)
        ms = m - mh
        self.n, self.mh, self.ms, self.m = n, mh, ms, m
        self.slices = []
        r = 0
        for c in counts:
            self.slices.append(slice(r, r + c))
            r += c
        self.k1 = np.concatenate([np.full(c, b.k1) for b, c in zip(barriers, counts, strict=True)])
        self.k2 = np.concatenate([np.full(c, b.k2) for b, c in zip(barriers, counts, strict=True)])
        relax_w = np.concatenate(
            [np.full(c, b.relax_weight if b.relax_weight is not None else hard_w)
             for b, c in zip(barriers, counts, strict=True) if not b.soft]
        ) if mh else np.zeros(0)
        # slacks: one per soft row, or one per group of rows (Barrier.slack_groups);
        # slack_map (ms × ns) maps slack variables to soft rows
        soft_w_l: list[np.ndarray] = []
        blocks: list[np.ndarray] = []
        for b, c in zip(barriers, counts, strict=True):
            if not b.soft or c == 0:
                continue
            w = b.slack_weights()
            assert w is not None
            groups = b.slack_groups(c)
            if groups is not None:
                k = int(groups.max()) + 1
                bl = np.zeros((c, k))
                bl[np.arange(c), groups] = 1.0
                wk = np.zeros(k)
                wk[groups] = w  # one weight per group (the rows of a group share it)
                soft_w_l.append(wk)
                blocks.append(bl)
            else:
                soft_w_l.append(w)
                blocks.append(np.eye(c))
        ns = sum(bl.shape[1] for bl in blocks)
        self.ns = ns
        self.slack_map = np.zeros((ms, ns))
        r0 = c0_ = 0
        for bl in blocks:
            self.slack_map[r0:r0 + bl.shape[0], c0_:c0_ + bl.shape[1]] = bl
            r0 += bl.shape[0]
            c0_ += bl.shape[1]
        soft_w = np.concatenate(soft_w_l) if ns else np.zeros(0)
        nz0, nz1 = n + ns, n + ns + mh
        # level 0: z = [τ, δ_soft]
        self.P0 = np.zeros((nz0, nz0))
        self.P0[n:, n:] = np.diag(2.0 * soft_w)
        self.c0 = np.zeros(nz0)
        self.A0 = np.zeros((m, nz0))
        self.A0[mh:, n:] = -self.slack_map
        self.b0 = np.zeros(m)
        self.lb0 = np.concatenate((tl.lower, np.zeros(ns)))
        self.ub0 = np.concatenate((tl.upper, np.full(ns, INF)))
        # level 1: z = [τ, δ_soft, δ_hard]
        self.P1 = np.zeros((nz1, nz1))
        self.P1[n:nz0, n:nz0] = self.P0[n:, n:]
        self.P1[nz0:, nz0:] = np.diag(2.0 * relax_w)
        self.c1 = np.zeros(nz1)
        self.A1 = np.zeros((m, nz1))
        self.A1[:mh, nz0:] = -np.eye(mh)
        self.lb1 = np.concatenate((self.lb0, np.zeros(mh)))
        self.ub1 = np.concatenate((self.ub0, np.full(mh, INF)))
        self.tau_lower = tl.lower.copy()
        self.tau_upper = tl.upper.copy()
        self.row_scale = np.ones(m)


class RCBFQP:
    """Passive DS control with exponential-CBF constraints, one QP per control step.

    Args:
        law: the nominal passive law (gives τ_ref, F, J⁺ᵀ).
        barriers: C1–C4 constraint objects (any number, unique names); hard ones are kept,
            soft ones relaxed with slacks.
        torque_limits: actuator box (N·m).
        config: weights and tolerances (gains and margins live in the barriers; see
            :func:`build_controller` to make both from one :class:`ControllerConfig`).
        solver: back-end name (``"auto"``, ``"daqp"``, ``"quadprog"``) or a factory returning a
            new :class:`~boundary_learn.control.qp_solvers.QPSolver`; two instances are made
            (level 0 and level 1 problems have different sizes, each keeps its warm start).

    The rows are those of every barrier's :meth:`~Barrier.compute_qp_inequalities`; for speed
    the ECBF transform (:func:`~boundary_learn.control.constraints.base.ecbf_rows`, the one
    implementation) is applied once to all barriers' stacked values with per-row gains instead
    of once per barrier (same numbers). Build one from constraint names with
    :func:`~boundary_learn.control.factory.build_controller`.
    """

    def __init__(
        self,
        law: PassiveDSLaw,
        barriers: Sequence[Barrier],
        torque_limits: TorqueLimits,
        config: ControllerConfig | None = None,
        solver: str | Callable[[], QPSolver] = "auto",
        torque_rate: TorqueRateLimit | None = None,
    ) -> None:
        self.law = law
        self.config = config or ControllerConfig()
        names = [b.name for b in barriers]
        if len(set(names)) != len(names):
            raise ValueError(f"barrier names must be unique, got {names}")
        self.hard = [b for b in barriers if not b.soft]
        self.soft = [b for b in barriers if b.soft]
        self.barriers = self.hard + self.soft
        self._torque_limits = torque_limits
        self.n = torque_limits.n
        tol = self.config.solver_primal_tol
        if isinstance(solver, str):
            name = solver
            self._solvers = [make_solver(name, primal_tol=tol), make_solver(name, primal_tol=tol)]
        else:
            self._solvers = [solver(), solver()]
        self.solver_name = self._solvers[0].name
        if torque_rate is not None and torque_rate.n != self.n:
            raise ValueError(f"torque-rate limits for {torque_rate.n} joints, controller has "
                             f"{self.n}")
        self.torque_rate = torque_rate
        self.last_command: np.ndarray | None = None  #: τₖ₋₁ (N·m); None: G(q) at the next step
        self._layout: _Layout | None = None
        self._eye = np.eye(self.n)
        self._wj_eye = self.config.w_joint * self._eye
        self._gauss = self.config.objective == "gauss"
        self._w_task_one = self.config.w_task == 1.0
        self._two_w_task = 2.0 * self.config.w_task

    @property
    def torque_limits(self) -> TorqueLimits:
        return self._torque_limits

    @torque_limits.setter
    def torque_limits(self, tl: TorqueLimits) -> None:
        if tl.n != self.n:
            raise ValueError(f"torque limits for {tl.n} joints, controller has {self.n}")
        self._torque_limits = tl
        self._layout = None  # rebuilt (bounds) at the next step

    # ------------------------------------------------------------------ assembly
    def _layout_for(self, counts: tuple[int, ...]) -> _Layout:
        lay = self._layout
        if lay is None or lay.counts != counts:
            lay = _Layout(self.n, self.barriers, counts, self._torque_limits,
                          self.config.hard_relax_weight)
            self._layout = lay
            for s in self._solvers:
                s.reset()
        return lay

    def assemble(self, state: RobotState) -> QPProblem:
        """Validate ``state`` and build the level-0 QP (into preallocated buffers)."""
        if not state.trusted:
            state.validate()
        if state.n != self.n:
            raise InvalidStateError(f"state has {state.n} joints, controller {self.n}")
        cfg = self.config
        n = self.n
        cmd = self.law.compute(state)
        vals = [b.evaluate(state) for b in self.barriers]
        counts = tuple([v.h.shape[0] for v in vals])
        lay = self._layout
        if lay is None or lay.counts != counts:
            lay = self._layout_for(counts)
        mh = lay.mh
        h = np.concatenate([v.h for v in vals])
        grad = np.concatenate([v.grad for v in vals])
        curv = np.concatenate([v.curvature for v in vals])
        # ECBF rows of all barriers at once (the per-barrier transform, per-row gains):
        # G = −∇h H⁻¹,  h_qp = k₁h + k₂ḣ + q̇ᵀ∇²h q̇ − ∇h H⁻¹ bias
        G, rhs, hdot = ecbf_rows(grad, h, curv, lay.k1, lay.k2, state)
        # objective: (τ − τ_ref)ᵀ Q (τ − τ_ref) + δᵀΠδ, Q = w_task·H⁻¹ (Gauss, default) or
        # Q = w_task J⁺J⁺ᵀ + w_joint I (the paper's task-force metric)
        if self._gauss:
            # (H⁻¹·w)·2 = H⁻¹·(2w) exactly (a factor 2 is exact), so P's block is one product;
            # w = 1 (the default): Q is the state's own H⁻¹ (read only), no copy
            minv = state.mass_inverse
            Q = minv if self._w_task_one else minv * cfg.w_task
            np.multiply(minv, self._two_w_task, out=lay.P0[:n, :n])
        else:
            jpt = cmd.Jpinv_T
            Q = jpt.T @ jpt
            if cfg.w_task != 1.0:
                Q *= cfg.w_task
            Q += self._wj_eye
            np.multiply(Q, 2.0, out=lay.P0[:n, :n])
        np.matmul(Q, cmd.tau_ref * -2.0, out=lay.c0[:n])
        # rows: hard ones scaled to unit row norm (a row without authority, ‖G_i‖ ≤ 1e-9, is
        # scaled by 1e9 instead: same feasible set), soft rows as they are. A = G·s, b = h_qp·s.
        scale = lay.row_scale
        np.power(np.maximum(np.vecdot(G, G), 1e-18), -0.5, out=scale)
        scale[mh:] = 1.0
        np.multiply(G, scale[:, None], out=lay.A0[:, :n])
        np.multiply(rhs, scale, out=lay.b0)
        # finite b and c imply a finite A: every b_i = s_i(k₁h_i + k₂ḣ_i + c_i − M_i·bias) sums a
        # product of row i of M = ∇h H⁻¹ with the (finite) bias, so a NaN/inf anywhere in row i
        # of ∇h or M makes b_i non-finite (inf·0 = NaN); and |A_ij| = |M_ij|·s_i ≤ 1 on the unit-
        # scaled hard rows, A_ij = M_ij on the soft ones, the slack columns are constant
        if not math.isfinite(float(np.add.reduce(lay.b0)) + float(np.add.reduce(lay.c0))):
            bad = [b.name for b, sl in zip(self.barriers, lay.slices, strict=True)
                   if not (np.isfinite(G[sl]).all() and np.isfinite(rhs[sl]).all())]
            if bad:
                raise InvalidStateError(
                    f"constraint(s) {bad} produced non-finite QP rows (check the evaluator "
                    "outputs for this state)"
                )
            raise InvalidStateError("the QP objective is not finite (check J and τ_ref)")
        return QPProblem(
            P=lay.P0,
            c=lay.c0,
            A=lay.A0,
            b=lay.b0,
            lb=lay.lb0,
            ub=lay.ub0,
            n=n,
            n_soft=lay.ns,
            slack_map=lay.slack_map,
            hard_rows=slice(0, mh),
            soft_rows=slice(mh, lay.m),
            slices=lay.slices,
            command=cmd,
            Q_tau=Q,
            barriers=self.barriers,
            rows=(G, rhs, h, hdot),
        )

    # ------------------------------------------------------------------ solve
    def _solve(self, level: int, lay: _Layout) -> tuple[QPResult, float]:
        t0 = time.perf_counter()
        if level == 0:
            res = self._solvers[0].solve(lay.P0, lay.c0, lay.A0, lay.b0, lay.lb0, lay.ub0)
        else:
            res = self._solvers[1].solve(lay.P1, lay.c1, lay.A1, lay.b0, lay.lb1, lay.ub1)
        dt = time.perf_counter() - t0
        if res.x is not None and not math.isfinite(float(np.add.reduce(res.x))):
            res = QPResult(None, "failed", res.iterations, "non-finite solution")
        return res, dt

    def _brake_torque(self, state: RobotState) -> np.ndarray:
        """τ_b = (C q̇ + G − τ_ext) − H·k_b·q̇: the torque giving q̈ = −k_b q̇ (N·m)."""
        return state.bias - state.H @ (self.config.brake_gain * state.dq)

    def _brake(self, state: RobotState, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(self._brake_torque(state), lo), hi)

    def _set_torque_box(self, state: RobotState, lay: _Layout) -> tuple[np.ndarray, np.ndarray]:
        """This step's box on τ: the torque limits ∩ the torque-rate box around τₖ₋₁."""
        n = self.n
        tl = self._torque_limits
        if self.torque_rate is None:
            return tl.lower, tl.upper
        prev = self.last_command if self.last_command is not None else state.G
        lo, hi = self.torque_rate.box(prev, tl.lower, tl.upper)
        lay.lb0[:n] = lo
        lay.ub0[:n] = hi
        return lo, hi  # level 1's copies (lb1, ub1) are set when level 1 runs

    def step(self, state: RobotState) -> tuple[np.ndarray, StepDiagnostics]:
        """One control step: τ (n,) and its :class:`StepDiagnostics`."""
        t_start = time.perf_counter()
        prob = self.assemble(state)
        lay = self._layout
        assert lay is not None
        lo, hi = self._set_torque_box(state, lay)
        cfg = self.config
        n, ms = self.n, lay.ns
        level, reason = 0, ""
        res, solve_t = self._solve(0, lay)
        z: np.ndarray | None = res.x
        if z is None:
            level = 1
            reason = f"level 0 {res.status} ({res.message})"
            lay.P1[: n + ms, : n + ms] = lay.P0
            lay.c1[: n + ms] = lay.c0
            # level 1 gives up tracking: the torque term pulls towards the braking torque
            # τ_b = bias − H·k_b·q̇ (q̈ = −k_b q̇) instead of τ_ref
            lay.c1[:n] = lay.P0[:n, :n] @ self._brake_torque(state) * -1.0
            lay.A1[:, : n + ms] = lay.A0
            lay.lb1[:n] = lo
            lay.ub1[:n] = hi
            res, dt = self._solve(1, lay)
            solve_t += dt
            z = res.x
            if z is None:
                level = 2
                reason += f"; level 1 {res.status} ({res.message}): braking"
        if z is None:
            tau = self._brake(state, lo, hi)
            delta = np.zeros(lay.ms)
            dhard = None
        else:
            tau = np.minimum(np.maximum(z[:n], lo), hi)
            delta = np.maximum(z[n : n + ms], 0.0)
            if ms != lay.ms:
                delta = lay.slack_map @ delta  # per soft row
            dhard = np.maximum(z[n + ms :], 0.0) if level == 1 else None
        dissipative: bool | None = None
        if level > 0 and cfg.fallback_dissipative:
            tau, dissipative = dissipative_projection(tau, state.dq, state.G, lo, hi)
        cmd = prob.command
        passive = level == 0 and float(np.abs(tau - cmd.tau_ref).max()) <= cfg.passive_tol
        diag = StepDiagnostics(
            tau=tau,
            tau_ref=cmd.tau_ref,
            F=cmd.F,
            passive=passive,
            fallback_level=level,
            fallback_reason=reason,
            solver=self.solver_name,
            solver_status=res.status,
            iterations=res.iterations,
            solve_time_s=solve_t,
            _problem=prob,
            _slices=lay.slices,
            _delta=delta,
            _dhard=dhard,
            _row_scale=lay.row_scale.copy(),
            _n_hard=lay.mh,
            _active_tol=cfg.active_tol,
            _tau_bounds=(lo, hi),
            power_W=float(state.dq @ (tau - state.G)),
            dissipative=dissipative,
        )
        if self.torque_rate is not None:
            self.last_command = tau.copy()
        diag.step_time_s = time.perf_counter() - t_start
        return tau, diag

    def reset(self) -> None:
        """Forget warm starts and stateful pieces (damping basis, every barrier's
        :meth:`~Barrier.reset`, e.g. the time-difference curvature; the last command)."""
        for s in self._solvers:
            s.reset()
        self.law.reset()
        self.last_command = None
        for b in self.barriers:
            b.reset()


"""Kronander–Billard passive DS tracking law and the nominal torque τ_ref (paper eq. 3).

Task-space force (N), d = 3 for the end-effector position:

    F = −D(x)(ẋ − f(x)),        D = V Λ Vᵀ,   V = [v₁ … v_d] orthonormal,  v₁ = f/‖f‖,

so f is an eigenvector of D with eigenvalue λ₁ (Df = λ₁f), which is what the passivity proof
needs. Gravity is compensated in joint space (not through G_x = J⁺ᵀG, which misses the nullspace of
a redundant arm), and the nullspace — 4-D for 7 joints and a 3-D task — gets damping:

    τ_ref = G(q) + JᵀF − (I − JᵀJ⁺ᵀ) d_N q̇,          J⁺ᵀ = (JJᵀ + μ²I)⁻¹J.

With f = −∇P the storage S = ½q̇ᵀHq̇ + λ₁P(x) satisfies Ṡ = −ẋᵀDẋ − d_N q̇ᵀ(I − J⁺J)q̇ + q̇ᵀτ_ext
≤ q̇ᵀτ_ext (exactly for μ = 0): the closed loop is passive w.r.t. (τ_ext, q̇).

A kinematic d_N damps a light wrist joint in milliseconds but the heavy shoulder joints over
seconds (time constant Hᵢᵢ/d_N), so a redundant arm parked at its target can keep drifting
through its nullspace. The optional mass-weighted term (``null_damping_rate`` k_N, s⁻¹)

    τ_N,H = −k_N (H − JᵀΛJ) q̇,      Λ = (JH⁻¹Jᵀ + μ²I)⁻¹,

gives q̈ = −k_N q̇ in the dynamically consistent nullspace (time constant 1/k_N for every joint).
H − JᵀΛJ = H^{1/2}(I − Π)H^{1/2} with Π an orthogonal projector is symmetric PSD, so
q̇ᵀτ_N,H ≤ 0 (it adds −k_N q̇ᵀ(H − JᵀΛJ)q̇ ≤ 0 to Ṡ: still passive), and ΛJH⁻¹τ_N,H = 0 (no task
acceleration) for μ = 0.

Basis construction (:class:`DampingBasis`): the first basis is a Householder reflection (never NaN:
its vector u + sign(u₀)e₁ has norm ≥ 1 for every unit u, including f along any axis). Afterwards
the previous basis is carried along by the minimal rotation taking the old v₁ to the new one, so
v₂…v_d vary continuously with f (no jump when f crosses an axis or a coordinate plane); a
Householder restart is used only when f turns by more than ~170° in one step. When ‖f‖ drops below
``min_speed`` (at the attractor) the last basis is kept. If the perpendicular eigenvalues are all
equal (the default), D = λ₁v₁v₁ᵀ + λ₂(I − v₁v₁ᵀ) does not depend on v₂…v_d at all.
"""

from __future__ import annotations

import math

import numpy as np

from boundary_learn.control.ds import ConservativeDS
from boundary_learn.control.linalg import inv_det
from boundary_learn.control.state import RobotState

__all__ = [
    "DampingBasis",
    "PassiveCommand",
    "PassiveDSLaw",
    "damping_matrix",
    "householder_basis",
]


def householder_basis(u: np.ndarray) -> np.ndarray:
    """Orthonormal (d, d) V with V[:, 0] = u/‖u‖, from one Householder reflection.

    H = I − 2wwᵀ/(wᵀw) with w = û + s·e₁, s = sign(û₀) (s = 1 for û₀ = 0), maps e₁ to −s·û;
    ‖w‖² = 2(1 + |û₀|) ≥ 2, so there is no division by ~0 for any direction. ``u`` must be non-zero.
    """
    u = np.asarray(u, dtype=np.float64)
    m = float(np.max(np.abs(u)))  # pre-scale: no under/overflow in the norm
    if not m > 0.0 or not np.isfinite(m):
        raise ValueError(f"householder_basis needs a finite non-zero vector, got {u}")
    uh = u / m
    uh /= np.linalg.norm(uh)
    s = 1.0 if uh[0] >= 0.0 else -1.0
    w = uh.copy()
    w[0] += s
    V = np.eye(u.shape[0]) - (2.0 / float(w @ w)) * np.outer(w, w)
    V[:, 0] *= -s
    return V


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Minimal rotation R (3×3) with R a = b for unit a, b; None when nearly antiparallel.

    Rodrigues: R = I + [k]× + [k]×²/(1 + c), k = a × b, c = a·b.
    """
    c = float(a @ b)
    if c < -0.985:
        return None
    k0, k1, k2 = _cross3(a, b).tolist()
    K = np.array(((0.0, -k2, k1), (k2, 0.0, -k0), (-k1, k0, 0.0)))
    return np.eye(3) + K + (K @ K) * (1.0 / (1.0 + c))


class DampingBasis:
    """Stateful, continuous orthonormal basis with v₁ along f (see the module docstring).

    Args:
        d: task dimension.
        min_speed: ‖f‖ (m/s) below which the last basis is kept.
    """

    def __init__(self, d: int = 3, min_speed: float = 1e-6) -> None:
        self.d = d
        self.min_speed = float(min_speed)
        self.V: np.ndarray = np.eye(d)
        self._initialised = False

    def reset(self) -> None:
        self.V = np.eye(self.d)
        self._initialised = False

    def update(self, f: np.ndarray) -> np.ndarray:
        """Basis for the desired velocity f (d,); returns V (d, d), V[:, 0] = f/‖f‖."""
        nf = float(np.linalg.norm(f))
        if not np.isfinite(nf):
            raise ValueError(f"f(x) is not finite: {f}")
        if nf < self.min_speed:
            return self.V  # keep the last basis at (or very near) the attractor
        u = f / nf
        R = _rotation_between(self.V[:, 0], u) if (self._initialised and self.d == 3) else None
        if R is None:
            V = householder_basis(u)
        else:
            V = R @ self.V
            # Remove round-off drift: exact v₁, Gram–Schmidt v₂, v₃ = v₁ × v₂.
            V[:, 0] = u
            v2 = V[:, 1] - (V[:, 1] @ u) * u
            V[:, 1] = v2 / np.linalg.norm(v2)
            V[:, 2] = _cross3(u, V[:, 1])
        self.V = V
        self._initialised = True
        return V


def damping_matrix(V: np.ndarray, lambdas: np.ndarray) -> np.ndarray:
    """D = V diag(λ) Vᵀ (N·s/m), symmetric by construction, PSD for λ ≥ 0."""
    D = (V * lambdas) @ V.T
    return 0.5 * (D + D.T)


class PassiveCommand:
    """Output of :meth:`PassiveDSLaw.compute`.

    Attributes:
        f: (d,) desired velocity f(x) (m/s). xdot: (d,) ẋ = Jq̇ (m/s).
        F: (d,) task force −D(ẋ − f) (N). D: (d, d) damping (N·s/m; built on first access).
        Jpinv_T: (d, n) J⁺ᵀ = (JJᵀ + μ²I)⁻¹J (1/m): task force produced by a torque.
        tau_task: (n,) JᵀF. tau_null: (n,) nullspace damping. tau_ref: (n,) G + JᵀF + tau_null.
    """

    __slots__ = ("F", "Jpinv_T", "_D", "_dfac", "f", "tau_null", "tau_ref", "tau_task", "xdot")

    def __init__(
        self,
        f: np.ndarray,
        xdot: np.ndarray,
        F: np.ndarray,
        D: np.ndarray | None,
        Jpinv_T: np.ndarray,
        tau_task: np.ndarray,
        tau_null: np.ndarray,
        tau_ref: np.ndarray,
        *,
        damping_factors: tuple[float, float, np.ndarray] | None = None,
    ) -> None:
        if D is None and damping_factors is None:
            raise ValueError("PassiveCommand needs D or its isotropic factors (λ⊥, λ₁ − λ⊥, u)")
        self.f, self.xdot, self.F, self.Jpinv_T = f, xdot, F, Jpinv_T
        self.tau_task, self.tau_null, self.tau_ref = tau_task, tau_null, tau_ref
        self._D = D
        self._dfac = damping_factors

    @property
    def D(self) -> np.ndarray:
        """(d, d) damping matrix V Λ Vᵀ (N·s/m)."""
        if self._D is None:
            assert self._dfac is not None
            lperp, dl, u = self._dfac
            self._D = lperp * np.eye(u.shape[0]) + (dl * u)[:, None] * u
        return self._D


class PassiveDSLaw:
    """Nominal passive controller τ_ref for a conservative DS (see the module docstring).

    Args:
        ds: the motion plan, f(x) = −∇P(x).
        damping: (λ₁, …, λ_d) N·s/m, λ₁ along f.
        null_damping: d_N (N·m·s/rad) in the nullspace of J.
        null_damping_rate: k_N (s⁻¹) of the mass-weighted nullspace damping
            −k_N(H − JᵀΛJ)q̇ (see the module docstring); 0 = off.
        pinv_damping: μ (m) of the damped pseudo-inverse.
        min_speed: ‖f‖ below which the damping basis is frozen (m/s).
    """

    def __init__(
        self,
        ds: ConservativeDS,
        damping: tuple[float, ...] | np.ndarray = (80.0, 80.0, 80.0),
        null_damping: float = 2.0,
        pinv_damping: float = 1e-3,
        min_speed: float = 1e-6,
        null_damping_rate: float = 0.0,
    ) -> None:
        self.ds = ds
        if not null_damping_rate >= 0.0:
            raise ValueError(f"null_damping_rate must be >= 0, got {null_damping_rate}")
        self.null_rate = float(null_damping_rate)
        self.lambdas = np.asarray(damping, dtype=np.float64)
        if np.any(self.lambdas < 0):
            raise ValueError("damping eigenvalues must be >= 0")
        self.null_damping = float(null_damping)
        self.mu2 = float(pinv_damping) ** 2
        self.basis = DampingBasis(self.lambdas.shape[0], min_speed)
        # λ₂ = … = λ_d: D = λ₂I + (λ₁ − λ₂)v₁v₁ᵀ exactly, no need for v₂ … v_d.
        self._isotropic = bool(np.all(self.lambdas[1:] == self.lambdas[1])) if len(
            self.lambdas
        ) > 1 else True
        self._u = np.eye(self.lambdas.shape[0])[0]
        d = self.lambdas.shape[0]
        self._lperp = float(self.lambdas[1]) if d > 1 else 0.0
        self._l1 = float(self.lambdas[0])
        self._mu2_eye = self.mu2 * np.eye(d)

    def reset(self) -> None:
        """Forget the damping basis / direction (start of a new run)."""
        self.basis.reset()
        self._u = np.eye(self.lambdas.shape[0])[0]

    @property
    def lambda1(self) -> float:
        return float(self.lambdas[0])

    def storage(self, state: RobotState) -> float:
        """S = ½q̇ᵀHq̇ + λ₁P(x) (J): non-increasing without τ_ext under τ_ref (continuous time)."""
        return 0.5 * float(state.dq @ state.H @ state.dq) + self.lambda1 * self.ds.potential(
            state.x
        )

    def compute(self, state: RobotState) -> PassiveCommand:
        """F, D and τ_ref at ``state``."""
        J = state.J
        d = J.shape[0]
        if d != self.lambdas.shape[0]:
            raise ValueError(f"task dimension {d} != number of damping eigenvalues "
                             f"{self.lambdas.shape[0]}")
        f = self.ds.f(state.x)
        dq = state.dq
        xdot = J @ dq
        e = xdot - f
        D: np.ndarray | None = None
        if self._isotropic:
            # D = λ⊥I + (λ₁ − λ⊥)uuᵀ, so F = −λ⊥e − (λ₁ − λ⊥)(u·e)u without forming D
            nf = math.sqrt(float(f @ f))
            if nf >= self.basis.min_speed:
                self._u = f / nf  # else keep the last direction (at the attractor)
            u = self._u
            dl = self._l1 - self._lperp
            F = (-self._lperp) * e - (dl * float(u @ e)) * u
        else:
            D = damping_matrix(self.basis.update(f), self.lambdas)
            F = -D @ e
        jpt = inv_det(state.jjt + self._mu2_eye)[0] @ J  # J⁺ᵀ (d, n)
        jt = J.T
        tau_task = jt @ F
        # −(I − Jᵀ J⁺ᵀ) d_N q̇  (J⁺ᵀJᵀ = I, so J⁺ᵀ tau_null = 0: no task force)
        tau_null = self.null_damping * (jt @ (jpt @ dq) - dq)
        if self.null_rate > 0.0:
            # −k_N (H − JᵀΛJ) q̇, Λ = (JH⁻¹Jᵀ)⁻¹: q̈ = −k_N q̇ in the dynamically consistent
            # nullspace, the same time constant 1/k_N for heavy and light joints; symmetric PSD,
            # so it only dissipates, and J̄ᵀ = ΛJH⁻¹ maps it to zero task force
            jmi = J @ state.mass_inverse
            lam = inv_det(jmi @ jt + self._mu2_eye)[0]
            tau_null = tau_null - self.null_rate * (state.H @ dq - jt @ (lam @ (J @ dq)))
        tau_ref = state.G + tau_task + tau_null
        return PassiveCommand(f, xdot, F, D, jpt, tau_task, tau_null, tau_ref,
                              damping_factors=None if D is not None else (self._lperp, dl, u))

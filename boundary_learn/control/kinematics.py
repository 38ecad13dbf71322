"""Closed-form first- and second-order derivatives of a point Jacobian (numpy, vectorised).

Input is the 6×n Jacobian of a frame in the world-aligned convention (Pinocchio's
``LOCAL_WORLD_ALIGNED``): rows 0–2 the linear velocity of the frame origin p, rows 3–5 the angular
velocity, so column j is ``[v_j; w_j]`` with ``w_j`` the joint axis (0 for prismatic joints and
for joints not supporting the frame) and ``v_j = w_j × (p − o_j)`` (revolute) or the axis
(prismatic).

For joints i, j in the support of the frame (a chain; Pinocchio indexes joints topologically, so
the lower index is the ancestor),

    ∂v_j/∂q_i = w_min(i,j) × v_max(i,j)                                   (kinematic Hessian)

which is symmetric in (i, j) as a Hessian must be (Jacobi identity). (Pinocchio's
``getFrameKinematicHessian`` is the derivative of the *spatial* Jacobian in its Lie-algebra
convention, not this plain ∂J/∂q_i of the world-aligned point Jacobian — they differ, checked
against finite differences — so the plain partials are computed here, vectorised over (i, j).)
Along a motion with velocity q̇ and zero acceleration, the axes move with
ẇ_j = (Σ_{k≤j} q̇_k w_k) × w_j and v̇_j = Σ_i q̇_i ∂v_j/∂q_i, so

    d/dt ∂v_j/∂q_i = ẇ_min × v_max + w_min × v̇_max,
    J̇ = Σ_i q̇_i ∂J/∂q_i,      J̈|_{q̈=0} = Σ_i q̇_i d/dt ∂J/∂q_i = Σ_ik q̇_i q̇_k ∂²J/∂q_i∂q_k.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "cross_columns",
    "kinematic_hessian_contract",
    "point_jacobian_derivatives",
    "point_jacobian_rates",
    "point_jacobian_second_rate",
    "skew",
]

# Levi-Civita symbol ε_abc; [w]×[a, c] = Σ_b ε_abc w_b
_EPS = np.zeros((3, 3, 3))
_EPS[0, 1, 2] = _EPS[1, 2, 0] = _EPS[2, 0, 1] = 1.0
_EPS[0, 2, 1] = _EPS[2, 1, 0] = _EPS[1, 0, 2] = -1.0
_SKEW = _EPS.transpose(0, 2, 1).reshape(9, 3)  # (_SKEW @ w).reshape(3, 3) = [w]×


def skew(w: np.ndarray) -> np.ndarray:
    """Skew matrices [w]× with [w]× v = w × v; w (..., 3) → (..., 3, 3)."""
    return (w @ _SKEW.T).reshape(*w.shape[:-1], 3, 3)


def cross_columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise cross product of (3, m) arrays (one ``einsum`` with ε_abc)."""
    return np.einsum("abc,bm,cm->am", _EPS, a, b)


_UPPER: dict[int, np.ndarray] = {}


def _upper(n: int) -> np.ndarray:
    m = _UPPER.get(n)
    if m is None:
        idx = np.arange(n)
        m = _UPPER[n] = (idx[:, None] <= idx[None, :])[:, None, :]  # (n, 1, n): i <= j
    return m


def kinematic_hessian(J6: np.ndarray) -> np.ndarray:
    """(..., n, 3, n) ∂J/∂q_i of the position Jacobian: dJ[..., i, :, j] = w_min × v_max."""
    n = J6.shape[-1]
    v = J6[..., :3, :]
    w = J6[..., 3:, :]
    # [w_i]× for every column i: (..., 9, n) → (..., n, 3, 3); then C[i, :, j] = w_i × v_j.
    sk = np.swapaxes(_SKEW @ w, -1, -2).reshape(*w.shape[:-2], n, 3, 3)
    c = sk @ v[..., None, :, :]
    return np.where(_upper(n), c, np.swapaxes(c, -1, -3))


def point_jacobian_rates(
    Jv: np.ndarray, Jw: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """J̇ and J̈|_{q̈=0} of the position Jacobian in O(n), without the (n, 3, n) kinematic Hessian.

    Same numbers as :func:`point_jacobian_derivatives` (see its docstring for the column sums):
    v̇_j = Ω_j × v_j + w_j × R_j, ẇ_j = Ω_j × w_j, then :func:`point_jacobian_second_rate`.

    Args:
        Jv, Jw: (3, n) linear and angular rows of the world-aligned frame Jacobian.
        dq: (n,) joint velocity (rad/s).

    Returns:
        Jdot (3, n) (m/(rad·s)) and Jddot (3, n) (m/(rad·s²)).
    """
    n = Jv.shape[-1]
    a = dq[:, None] * _prefix_tail(n)
    omega = Jw @ a[:, :n]  # Ω_j = Σ_{k≤j} q̇_k w_k
    tail = Jv @ a[:, n:]  # R_j = Σ_{i>j} q̇_i v_i
    c = cross_columns(np.concatenate((omega, Jw, omega), axis=1),
                      np.concatenate((Jv, tail, Jw), axis=1))
    jdot = c[:, :n] + c[:, n : 2 * n]
    wdot = c[:, 2 * n :]
    return jdot, point_jacobian_second_rate(np.concatenate((Jv, Jw, jdot, wdot)), dq)


def point_jacobian_second_rate(JJdot: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """J̈|_{q̈=0} (3, n) of the position Jacobian from the frame Jacobian and its time derivative.

    ``JJdot`` is (12, n): [Jv; Jw; J̇v; J̇w] (world-aligned, e.g. Pinocchio's
    ``getFrameJacobian`` and ``getFrameJacobianTimeVariation`` with ``LOCAL_WORLD_ALIGNED``).
    With Ω_j = Σ_{k≤j} q̇_k w_k, R_j = Σ_{i>j} q̇_i v_i, Ṙ_j = Σ_{i>j} q̇_i v̇_i,
    P_j = Σ_{k≤j} q̇_k ẇ_k (all four from one matmul),

        J̈_j = d/dt(Ω_j × v_j + w_j × R_j) = P_j × v_j + Ω_j × v̇_j + ẇ_j × R_j + w_j × Ṙ_j.

    The eight column blocks are gathered with two cached index arrays (one ``take`` each) and
    crossed in one ``einsum``.
    """
    n = JJdot.shape[-1]
    ia, ib = _second_rate_index(n)
    # columns: [prefix sums (n) | tail sums (n) | JJdot itself (n)] of all 12 rows
    big = np.concatenate((JJdot @ (dq[:, None] * _prefix_tail(n)), JJdot), axis=1)
    c = np.einsum("abc,bm,cm->am", _EPS, big.take(ia), big.take(ib))
    return np.add.reduce(c.reshape(3, 4, n), axis=1)


_SR: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _second_rate_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices into the (12, 3n) array of :func:`point_jacobian_second_rate` giving the
    (3, 4n) operands [P | Ω | ẇ | w] and [v | v̇ | R | Ṙ]."""
    m = _SR.get(n)
    if m is None:
        pre, tail, raw = 0, n, 2 * n  # column offsets of the three blocks
        v, w, vd, wd = 0, 3, 6, 9  # row offsets of Jv, Jw, J̇v, J̇w
        blocks_a = ((wd, pre), (w, pre), (wd, raw), (w, raw))
        blocks_b = ((v, raw), (vd, raw), (v, tail), (vd, tail))
        r = np.arange(3)[:, None]
        j = np.arange(n)[None, :]

        def flat(blocks: tuple[tuple[int, int], ...]) -> np.ndarray:
            return np.concatenate([(r0 + r) * 3 * n + c0 + j for r0, c0 in blocks], axis=1)

        m = _SR[n] = (flat(blocks_a), flat(blocks_b))
    return m


def kinematic_hessian_contract(Jv: np.ndarray, Jw: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(n,) g_i = ⟨B, ∂J/∂q_i⟩_F = Σ_aj B[a, j] ∂J[a, j]/∂q_i in O(n), for a (3, n) matrix B.

    With ∂v_j/∂q_i = w_min(i,j) × v_max(i,j) (see the module docstring) and the triple product,
    g_i = w_i · Σ_{j≥i} (v_j × B_j) + v_i · Σ_{j<i} (B_j × w_j). This is the gradient of
    functions of J such as the manipulability (∂MI/∂q_i = MI·⟨(JJᵀ)⁻¹J, ∂J/∂q_i⟩).
    ``Jv``, ``Jw``: (3, n) linear and angular rows of the world-aligned frame Jacobian.
    """
    n = Jv.shape[-1]
    x = np.concatenate((Jv, Jw, B), axis=1)  # (3, 3n)
    ia, ib, ip = _contract_index(n)
    c = np.einsum("abc,bm,cm->am", _EPS, x.take(ia), x.take(ib))  # [v × B | B × w]
    s = c @ _suffix_prefix(n)  # [Σ_{j≥i} (v_j × B_j) | Σ_{j<i} (B_j × w_j)]
    return np.add.reduce(np.vecdot(x.take(ip).T, s.T).reshape(2, n), axis=0)


_CI: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _contract_index(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat indices into [Jv | Jw | B] (3, 3n): operands [v | B], [B | w]; pairing [w | v]."""
    m = _CI.get(n)
    if m is None:
        r = np.arange(3)[:, None] * 3 * n
        j = np.arange(n)[None, :]
        v, w, b = j + r, n + j + r, 2 * n + j + r
        m = _CI[n] = (np.concatenate((v, b), axis=1), np.concatenate((b, w), axis=1),
                      np.concatenate((w, v), axis=1))
    return m


_SP: dict[int, np.ndarray] = {}


def _suffix_prefix(n: int) -> np.ndarray:
    """(2n, 2n) block-diagonal: [c | d] @ it = [Σ_{j≥i} c_j | Σ_{j<i} d_j]."""
    m = _SP.get(n)
    if m is None:
        idx = np.arange(n)
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n] = idx[:, None] >= idx[None, :]
        m[n:, n:] = idx[:, None] < idx[None, :]
        m = _SP[n] = m
    return m


def point_jacobian_derivatives(
    J6: np.ndarray, dq: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Kinematic Hessian and time derivatives of the position Jacobian of one frame origin.

    Args:
        J6: (6, n) world-aligned frame Jacobian [linear; angular] (m/rad, 1).
        dq: (n,) joint velocity (rad/s); ``None`` skips the time derivatives.

    Returns:
        dJ: (n, 3, n), ``dJ[i] = ∂J/∂q_i`` of the 3×n position Jacobian (m/rad²).
        Jdot: (3, n) J̇ = Σ_i q̇_i ∂J/∂q_i (m/(rad·s)), or None.
        Jddot: (3, n) J̈ at q̈ = 0, i.e. Σ_ik q̇_i q̇_k ∂²J/∂q_i∂q_k (m/(rad·s²)), or None.

    The time derivatives use O(n) column sums instead of the (n, 3, n) tensor: with
    Ω_j = Σ_{k≤j} q̇_k w_k (angular velocity of the body after joint j) and the tail sums
    R_j = Σ_{i>j} q̇_i v_i, Ṙ_j = Σ_{i>j} q̇_i v̇_i, P_j = Σ_{i≤j} q̇_i ẇ_i,

        v̇_j = Ω_j × v_j + w_j × R_j,            ẇ_j = Ω_j × w_j,
        J̈_j = P_j × v_j + Ω_j × v̇_j + ẇ_j × R_j + w_j × Ṙ_j.
    """
    dJ = kinematic_hessian(J6)
    if dq is None:
        return dJ, None, None
    n = J6.shape[-1]
    v = J6[:3]
    w = J6[3:]
    # Prefix / tail sums as one matmul: J6 @ [diag(q̇)U | diag(q̇)L], U[k, j] = [k <= j], L = [k > j].
    a = dq[:, None] * _prefix_tail(n)
    st = J6 @ a
    omega = st[3:, :n]  # Ω_j = Σ_{k≤j} q̇_k w_k
    tail = st[:3, n:]  # R_j = Σ_{i>j} q̇_i v_i
    jdot = (dq @ dJ.reshape(n, -1)).reshape(3, n)
    wdot = cross_columns(omega, w)
    st2 = np.concatenate((jdot, wdot)) @ a
    tail_dot = st2[:3, n:]  # Ṙ_j = Σ_{i>j} q̇_i v̇_i
    p = st2[3:, :n]  # P_j = Σ_{i≤j} q̇_i ẇ_i
    # J̈_j = P_j × v_j + Ω_j × v̇_j + ẇ_j × R_j + w_j × Ṙ_j: four column blocks, one cross product
    c = cross_columns(
        np.concatenate((p, omega, wdot, w), axis=1),
        np.concatenate((v, jdot, tail, tail_dot), axis=1),
    )
    jddot = c.reshape(3, 4, n).sum(axis=1)
    return dJ, jdot, jddot


_PT: dict[int, np.ndarray] = {}


def _prefix_tail(n: int) -> np.ndarray:
    m = _PT.get(n)
    if m is None:
        idx = np.arange(n)
        m = _PT[n] = np.concatenate(
            ((idx[:, None] <= idx[None, :]), (idx[:, None] > idx[None, :])), axis=1
        ).astype(float)
    return m

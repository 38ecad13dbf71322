"""The robot state the controller consumes, and a Pinocchio filler for it.

:class:`RobotState` is plain numpy data: a user with a real robot fills it from their own model
(e.g. libfranka's mass matrix, Coriolis and gravity vectors, and Jacobian) instead of Pinocchio.
Rigid-body model (paper eq. 1):

    H(q)q̈ + C(q, q̇)q̇ + G(q) = τ + τ_ext,          nle = C(q, q̇)q̇ + G(q),

task space x = end-effector position (d = 3, m), J = ∂x/∂q (d×n), ẋ = Jq̇.

:class:`PinocchioDynamics` builds everything from the reduced 7-DoF Panda model (fingers locked,
q in ``RobotModel.joint_names`` order), including the closed-form second-order kinematics of the
end-effector Jacobian (:mod:`boundary_learn.control.kinematics`) that the singularity constraint
uses. Pinocchio is imported only when a :class:`PinocchioDynamics` is built.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.control.kinematics import kinematic_hessian, point_jacobian_second_rate
from boundary_learn.errors import BoundaryLearnError

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel

__all__ = ["InvalidStateError", "PinocchioDynamics", "RobotState"]


class InvalidStateError(BoundaryLearnError, ValueError):
    """A state array has the wrong shape or contains NaN/inf."""


def _check(name: str, a: np.ndarray, shape: tuple[int, ...]) -> None:
    if not isinstance(a, np.ndarray):
        raise InvalidStateError(
            f"RobotState.{name} must be a numpy array, got {type(a).__name__}"
        )
    if a.shape != shape:
        raise InvalidStateError(f"RobotState.{name} has shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise InvalidStateError(f"RobotState.{name} contains NaN or inf: {a}")


def as_vector(name: str, a: Any, n: int) -> np.ndarray:
    """A finite float64 copy of ``a`` of shape (n,), or :class:`InvalidStateError`."""
    try:
        v = np.array(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InvalidStateError(f"{name} is not a numeric vector: {e}") from None
    if v.shape != (n,):
        raise InvalidStateError(f"{name} has shape {v.shape}, expected ({n},)")
    # one reduction: a finite sum means finite entries (an overflowing sum is re-checked)
    if not math.isfinite(float(np.add.reduce(v))) and not np.isfinite(v).all():
        raise InvalidStateError(f"{name} contains NaN or inf: {v}")
    return v


@dataclass
class RobotState:
    """One sample of the robot's state and dynamics (SI units).

    Attributes:
        q: (n,) joint positions (rad). dq: (n,) joint velocities (rad/s).
        H: (n, n) joint-space mass matrix (kg·m²), symmetric positive definite.
        nle: (n,) C(q, q̇)q̇ + G(q) (N·m).
        G: (n,) gravity torque G(q) (N·m).
        x: (d,) task position, the end-effector origin (m).
        J: (d, n) task Jacobian ∂x/∂q (m/rad).
        Minv: (n, n) H⁻¹; computed from H on first use when not given.
        Jw: (3, n) angular rows of the task frame's world-aligned Jacobian (rad/s per rad/s).
            With it the singularity constraint gets ∂J/∂q_i in O(n) (serial-chain formula of
            :mod:`boundary_learn.control.kinematics`); :meth:`kinematic_hessian` builds dJ from it.
        dJ: (n, d, n) kinematic Hessian, dJ[i] = ∂J/∂q_i; give it (or ``Jw``) for the singularity
            constraint.
        Jdot: (d, n) J̇ = Σ_i q̇_i ∂J/∂q_i.
        Jddot: (d, n) Σ_ik q̇_i q̇_k ∂²J/∂q_i∂q_k (J̈ at zero acceleration); needed by the exact
            curvature of the singularity constraint.
        tau_ext: (n,) estimate of τ_ext used in q̈ = H⁻¹(τ − nle + τ_ext); None means 0.
        t: time stamp (s), informational.
        trusted: set by a filler that validated its inputs and derived everything else itself
            (:class:`PinocchioDynamics`); the controller then skips :meth:`validate`. Leave False
            for states assembled by hand.
    """

    q: np.ndarray
    dq: np.ndarray
    H: np.ndarray
    nle: np.ndarray
    G: np.ndarray
    x: np.ndarray
    J: np.ndarray
    Minv: np.ndarray | None = None
    Jw: np.ndarray | None = None
    dJ: np.ndarray | None = None
    Jdot: np.ndarray | None = None
    Jddot: np.ndarray | None = None
    tau_ext: np.ndarray | None = None
    t: float | None = None
    trusted: bool = False
    _jjt: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    @property
    def d(self) -> int:
        return int(self.x.shape[0])

    @property
    def mass_inverse(self) -> np.ndarray:
        """H⁻¹ (computed once and cached in ``Minv``)."""
        if self.Minv is None:
            self.Minv = np.linalg.inv(self.H)
        return self.Minv

    def kinematic_hessian(self) -> np.ndarray | None:
        """(n, d, n) ∂J/∂q_i: ``dJ`` if given, else from ``J`` and ``Jw`` (None if neither)."""
        if self.dJ is None and self.Jw is not None:
            self.dJ = kinematic_hessian(np.concatenate((self.J, self.Jw)))
        return self.dJ

    @property
    def jjt(self) -> np.ndarray:
        """J Jᵀ (d, d), m²/rad² (computed once and cached; shared by the law and C4)."""
        a = self._jjt
        if a is None:
            a = self._jjt = self.J @ self.J.T
        return a

    @property
    def xdot(self) -> np.ndarray:
        """ẋ = J q̇ (m/s)."""
        return self.J @ self.dq

    @property
    def bias(self) -> np.ndarray:
        """The drift torque in q̈ = H⁻¹(τ − bias): nle − τ_ext (N·m)."""
        return self.nle if self.tau_ext is None else self.nle - self.tau_ext

    def validate(self) -> RobotState:
        """Check shapes and finiteness of every array; raise :class:`InvalidStateError`."""
        if not isinstance(self.q, np.ndarray) or self.q.ndim != 1:
            raise InvalidStateError(
                f"RobotState.q must be a 1-D numpy array, got {type(self.q).__name__} "
                f"with shape {np.shape(self.q)}"
            )
        n = self.q.shape[0]
        d = np.shape(self.x)[0] if np.ndim(self.x) == 1 else -1
        if d < 1:
            raise InvalidStateError(f"RobotState.x must be 1-D, got shape {np.shape(self.x)}")
        _check("q", self.q, (n,))
        _check("dq", self.dq, (n,))
        _check("H", self.H, (n, n))
        _check("nle", self.nle, (n,))
        _check("G", self.G, (n,))
        _check("x", self.x, (d,))
        _check("J", self.J, (d, n))
        for name, shape in (
            ("Minv", (n, n)),
            ("Jw", (3, n)),
            ("dJ", (n, d, n)),
            ("Jdot", (d, n)),
            ("Jddot", (d, n)),
            ("tau_ext", (n,)),
        ):
            a = getattr(self, name)
            if a is not None:
                _check(name, a, shape)
        return self


_SYM: dict[int, np.ndarray] = {}


def _sym_upper(a: np.ndarray) -> np.ndarray:
    """Symmetric copy of a square matrix from its upper triangle (Pinocchio fills only that;
    the strict lower triangle holds stale values). One gather with a cached index."""
    n = a.shape[0]
    idx = _SYM.get(n)
    if idx is None:
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        idx = _SYM[n] = (np.minimum(i, j) * n + np.maximum(i, j)).ravel()
    return a.take(idx).reshape(n, n)  # take reads a in C order, whatever its layout


class PinocchioDynamics:
    """Fill :class:`RobotState` from a Pinocchio model (one ``data`` per instance; not threadsafe).

    Per call: ``computeAllTerms`` (H, nle, G, joint Jacobians), ``computeMinverse``, the
    end-effector frame Jacobian (world-aligned; its angular rows go to ``Jw``), and — with
    ``second_order=True`` — J̇ (Pinocchio's ``getFrameJacobianTimeVariation``, the time
    derivative of the world-aligned Jacobian) and J̈|_{q̈=0} by the O(n) column sums of
    :func:`~boundary_learn.control.kinematics.point_jacobian_second_rate` (both checked against
    finite differences of Pinocchio's Jacobian in the tests). The (n, 3, n) kinematic Hessian is not
    formed; :meth:`RobotState.kinematic_hessian` builds it on request.

    q is the nv-vector of joint angles/positions (rad / m) in every method. Continuous joints
    (Pinocchio's (cos θ, sin θ), nq = 2, nv = 1) are converted by
    :class:`~boundary_learn.robot.pinocchio_model.ConfigurationMap` before each Pinocchio call;
    their ``lower``/``upper`` are [−π, π] (the range RobotModel samples and the learned models
    cover; the joint itself is unbounded).

    Args:
        model: a ``pinocchio.Model`` of revolute, prismatic and continuous joints.
        ee_frame: name of the task frame (its origin is x).
        second_order: also compute dJ, Jdot, Jddot (needed by the singularity constraint).
    """

    def __init__(self, model: Any, ee_frame: str, *, second_order: bool = True,
                 mimic: Any = None) -> None:
        import pinocchio as pin

        self._pin = pin
        self._cfg: Any = None  # q ↔ Pinocchio configuration map, only when nq != nv
        if model.nq != model.nv:
            from boundary_learn.robot.pinocchio_model import ConfigurationMap

            self._cfg = ConfigurationMap(model)
        if not model.existFrame(ee_frame):
            raise ValueError(f"frame {ee_frame!r} not in the Pinocchio model")
        self.model = model
        self.data = model.createData()
        self.ee_frame = ee_frame
        self.frame_id = model.getFrameId(ee_frame)
        self.second_order = second_order
        # mimic: a MimicMap when the model keeps mimic joints that follow a moving master
        # (Baxter's fingers): q (n) ↦ the model's coordinates; H, nle, G, J are projected
        self._mimic = mimic
        self.n = int(model.nv) if mimic is None else int(mimic.P.shape[1])
        names = [model.names[i] for i in range(1, model.njoints)]
        if self._cfg is None:
            lower = np.array(model.lowerPositionLimit, dtype=float)
            upper = np.array(model.upperPositionLimit, dtype=float)
        else:
            lower, upper = self._cfg.limits(model)
        effort = np.array(model.effortLimit, dtype=float)
        if mimic is not None:
            cols = [int(np.flatnonzero(mimic.P[:, k] == 1.0)[0]) for k in range(self.n)]
            by_v = {model.joints[i].idx_v: model.names[i] for i in range(1, model.njoints)}
            names = [by_v[c] for c in cols]
            lower, upper, effort = lower[cols], upper[cols], effort[cols]
        self.joint_names = tuple(names)
        self.lower, self.upper, self.effort = lower, upper, effort
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def pin_q(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration (nq,) of q (nv,): q itself unless there are continuous
        joints, whose angle θ becomes (cos θ, sin θ)."""
        if self._mimic is not None:
            q = self._mimic.q(q)
        return q if self._cfg is None else self._cfg.to_pinocchio(q)

    @classmethod
    def from_robot(cls, robot: RobotModel, *, second_order: bool = True) -> PinocchioDynamics:
        """Reduced model of a :class:`~boundary_learn.robot.RobotModel` (same joint order)."""
        from boundary_learn.robot.pinocchio_model import build_pinocchio

        pr = build_pinocchio(robot)
        ee = robot.end_effector
        return cls(pr.model, ee, second_order=second_order, mimic=pr.mimic)

    def compute(
        self,
        q: Any,
        dq: Any,
        *,
        tau_ext: np.ndarray | None = None,
        t: float | None = None,
    ) -> RobotState:
        """State at (q, q̇); ``tau_ext`` is an optional external-torque estimate (N·m)."""
        pin = self._pin
        m, d = self.model, self.data
        q = as_vector("q", q, self.n)
        dq = as_vector("dq", dq, self.n)
        qp = self.pin_q(q)
        mim = self._mimic
        dqm = dq if mim is None else mim.v(dq)
        pin.computeAllTerms(m, d, qp, dqm)
        fid = self.frame_id
        if self.second_order:
            pin.computeJointJacobiansTimeVariation(m, d, qp, dqm)
        pin.updateFramePlacement(m, d, fid)
        J6 = pin.getFrameJacobian(m, d, fid, self._lwa)
        jj = None
        if self.second_order:
            jj = np.concatenate((J6, pin.getFrameJacobianTimeVariation(m, d, fid, self._lwa)))
        if mim is None:
            H = _sym_upper(d.M)
            minv = _sym_upper(pin.computeMinverse(m, d, qp))
            nle, G = d.nle.copy(), d.g.copy()
        else:  # project onto q: H = PᵀH_mP, nle = Pᵀnle_m, J = J_mP (P constant)
            P = mim.P
            H = P.T @ _sym_upper(d.M) @ P
            H = 0.5 * (H + H.T)
            minv = np.linalg.inv(H)
            nle, G = P.T @ d.nle, P.T @ d.g
        Jv, Jw = (J6[:3], J6[3:]) if mim is None else (J6[:3] @ mim.P, J6[3:] @ mim.P)
        jdot = jddot = None
        if jj is not None:
            jdot = jj[6:9] if mim is None else jj[6:9] @ mim.P
            jddot = (point_jacobian_second_rate(jj, dq) if mim is None
                     else point_jacobian_second_rate(jj, dqm) @ mim.P)
        return RobotState(
            q=q,
            dq=dq,
            H=H,
            nle=nle,
            G=G,
            x=d.oMf[fid].translation.copy(),
            J=Jv,
            Minv=minv,
            Jw=Jw,
            Jdot=jdot,
            Jddot=jddot,
            tau_ext=None if tau_ext is None else as_vector("tau_ext", tau_ext, self.n),
            t=t,
            trusted=True,  # q, dq (and tau_ext) checked above; the rest comes from Pinocchio
        )

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q̈ = H⁻¹(τ − C q̇ − G) by the articulated-body algorithm (for simulating a plant)."""
        if self._mimic is None:
            return np.array(self._pin.aba(self.model, self.data, self.pin_q(q), dq, tau))
        st = self.compute(q, dq)
        return np.asarray(np.linalg.solve(st.H, np.asarray(tau, dtype=float) - st.nle))

    def frame_jacobian(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """(6, n) world-aligned Jacobian of ``frame`` (default: the task frame) at q."""
        pin = self._pin
        fid = self.frame_id if frame is None else self.model.getFrameId(frame)
        pin.computeJointJacobians(self.model, self.data, self.pin_q(q))
        pin.updateFramePlacements(self.model, self.data)
        J = np.array(pin.getFrameJacobian(self.model, self.data, fid, self._lwa))
        return J if self._mimic is None else J @ self._mimic.P

    def frame_position(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """(3,) world position of ``frame``'s origin (m) at q."""
        pin = self._pin
        fid = self.frame_id if frame is None else self.model.getFrameId(frame)
        pin.framesForwardKinematics(self.model, self.data, self.pin_q(q))
        return np.array(self.data.oMf[fid].translation)

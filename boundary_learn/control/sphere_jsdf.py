"""An analytic JSDF: one sphere per link, with exact derivatives in q (tests, benchmarks, demos).

    Γᵢ(q, x) = ‖x − pᵢ(q)‖ − ρᵢ   (m),

the distance from a point x to a sphere of radius ρᵢ whose centre pᵢ is fixed in link i's frame,
with pᵢ from Pinocchio forward kinematics. C^∞ away from the centre. With r = pᵢ − x,
u = r/‖r‖ and Jᵢ = ∂pᵢ/∂q (m/rad):

    ∇_q Γᵢ = Jᵢᵀu,
    ∇²_q Γᵢ = (JᵢᵀJᵢ − ∇Γᵢ∇Γᵢᵀ)/‖r‖ + Σ_a u_a ∂²pᵢ,a/∂q²          (kinematic Hessian, closed form),
    q̇ᵀ∇²Γᵢq̇ = (‖ṗᵢ‖² − (u·ṗᵢ)²)/‖r‖ + u·p̈ᵢ|_{q̈=0},   ṗᵢ = Jᵢq̇,

where p̈ᵢ|_{q̈=0} is the classical acceleration of the centre at zero joint acceleration
(Pinocchio's ``getFrameClassicalAcceleration``), so :meth:`SphereJSDF.evaluate_directional` is a
second, independent computation of the Hessian's quadratic form (checked against it in the tests).

The bodies come from the robot's profile (``[jsdf] sphere_links``,
:meth:`SphereJSDF.for_profile`); nothing here is specific to one arm.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.control.kinematics import skew
from boundary_learn.errors import ConfigError

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel
    from boundary_learn.robot.profile import RobotProfile

__all__ = ["SphereJSDF"]


class SphereJSDF:
    """Γᵢ(q, x) = ‖x − pᵢ(q)‖ − ρᵢ for one sphere per link (m), exact derivatives in q.

    Args:
        model: Pinocchio model (q order = the controller's).
        link_names: frames the spheres are attached to (a profile's ``sphere_links``; see
            :meth:`for_profile`).
        radii: ρᵢ (m), scalar or per link.
        offsets: (L, 3) sphere centres in the link frames (m); default the frame origins.
    """

    def __init__(
        self,
        model: Any,
        link_names: Sequence[str],
        radii: float | Sequence[float] = 0.06,
        offsets: np.ndarray | None = None,
    ) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = model.copy() if hasattr(model, "copy") else model
        if isinstance(link_names, str) or len(link_names) == 0:
            raise ConfigError(f"SphereJSDF needs a non-empty list of link names, got "
                              f"{link_names!r} (use the profile's [jsdf] sphere_links)")
        self._link_names = tuple(link_names)
        L = len(self._link_names)
        off = np.zeros((L, 3)) if offsets is None else np.asarray(offsets, dtype=float)
        if off.shape != (L, 3):
            raise ConfigError(f"SphereJSDF offsets must have shape ({L}, 3), got {off.shape}")
        self.radii = np.broadcast_to(np.asarray(radii, dtype=float), (L,)).copy()
        self.fids = []
        for name, o in zip(self._link_names, off, strict=True):
            if not self.model.existFrame(name):
                raise ConfigError(f"SphereJSDF: frame {name!r} is not in the Pinocchio model")
            f = self.model.frames[self.model.getFrameId(name)]
            placement = f.placement * pin.SE3(np.eye(3), o)
            fr = pin.Frame(f"jsdf_{name}", f.parentJoint, placement, pin.FrameType.OP_FRAME)
            self.fids.append(self.model.addFrame(fr, False))
        self.data = self.model.createData()
        self._cfg: Any = None  # continuous joints: q (nv) -> Pinocchio's (cos, sin) (nq)
        if self.model.nq != self.model.nv:
            from boundary_learn.robot.pinocchio_model import ConfigurationMap

            self._cfg = ConfigurationMap(self.model)
        self.joint_names = tuple(self.model.names[i] for i in range(1, self.model.njoints)
                                 if self.model.joints[i].nv > 0)  # mimic joints: none
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        # support mask: joint column k moves frame l iff joint k is an ancestor of its parent joint
        n = self.model.nv
        idx = np.arange(n)
        self._upper = idx[:, None] <= idx[None, :]
        self._mask = np.zeros((L, 1, n))
        for li, fid in enumerate(self.fids):
            for jid in self.model.supports[self.model.frames[fid].parentJoint]:
                if jid > 0:
                    iv = self.model.joints[jid].idx_v
                    self._mask[li, 0, iv : iv + self.model.joints[jid].nv] = 1.0

    @classmethod
    def for_profile(
        cls,
        profile: RobotProfile,
        model: Any = None,
        *,
        robot: RobotModel | None = None,
        radii: float | Sequence[float] = 0.06,
        offsets: np.ndarray | None = None,
    ) -> SphereJSDF:
        """Spheres on the profile's ``[jsdf] sphere_links`` (default: every collision link that
        a joint moves). ``model``: a Pinocchio model of the profile's robot (default: built from
        it, e.g. ``PinocchioDynamics.from_robot(robot).model``)."""
        if model is None or profile.sphere_links is None:
            robot = robot or profile.robot()
        if model is None:
            from boundary_learn.robot.pinocchio_model import build_pinocchio

            assert robot is not None
            model = build_pinocchio(robot).model
        links = profile.sphere_links
        if links is None:  # collision links below at least one joint
            assert robot is not None
            links = tuple(ln for ln in robot.collision_links if model.existFrame(ln)
                          and model.frames[model.getFrameId(ln)].parentJoint > 0)
        return cls(model, links, radii=radii, offsets=offsets)

    @property
    def link_names(self) -> tuple[str, ...]:
        return self._link_names

    def centres(self, q: np.ndarray) -> np.ndarray:
        """(L, 3) sphere centres pᵢ(q) (m)."""
        pin = self._pin
        q = np.asarray(q, dtype=float)
        pin.framesForwardKinematics(self.model, self.data,
                                    q if self._cfg is None else self._cfg.to_pinocchio(q))
        return np.array([self.data.oMf[f].translation for f in self.fids])

    def _jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres p (L, 3), their Jacobians Jv (L, 3, n) and the joint axes w (L, 3, n) that
        move them, from the world-frame joint Jacobians (call after forward kinematics)."""
        pin, m, d = self._pin, self.model, self.data
        pin.computeJointJacobians(m, d, q if self._cfg is None else self._cfg.to_pinocchio(q))
        # ^ world-frame spatial Jacobian [v_O; ω] of all joints
        pin.updateFramePlacements(m, d)
        p = np.array([d.oMf[f].translation for f in self.fids])  # (L, 3)
        js = d.J
        w = self._mask * js[3:]
        # velocity of the point p: v_O + ω × p = v_O − [p]× ω
        jv = self._mask * js[:3] - skew(p) @ w
        return p, jv, w

    def _one(self, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, jv, w = self._jacobians(q)
        r = p - x
        dist = np.maximum(np.sqrt(np.einsum("la,la->l", r, r)), 1e-9)
        u = r / dist[:, None]  # ∂‖p − x‖/∂p
        g = (u[:, None, :] @ jv)[:, 0, :]
        H = (np.swapaxes(jv, 1, 2) @ jv - g[:, :, None] * g[:, None, :]) / dist[:, None, None]
        # Σ_a u_a ∂²p_a/∂q_i∂q_j = u·(w_min × v_max) = (u × w_min)·v_max  (kinematic Hessian)
        c = np.swapaxes(skew(u) @ w, 1, 2) @ jv  # c[l, i, j] = (u × w_i)·v_j
        H += np.where(self._upper, c, np.swapaxes(c, 1, 2))
        return dist - self.radii, g, H

    def evaluate(
        self, q: np.ndarray, x: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q (n,), x (3,) → (L,), (L, n), (L, n, n); Q (B, n), X (B, 3) → (B, L), … ."""
        q = np.asarray(q, dtype=np.float64)
        x = np.asarray(x, dtype=np.float64)
        if q.ndim == 1:
            return self._one(q, x)
        outs = [self._one(qi, xi) for qi, xi in zip(q, x, strict=True)]
        return (
            np.stack([o[0] for o in outs]),
            np.stack([o[1] for o in outs]),
            np.stack([o[2] for o in outs]),
        )

    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray, x: np.ndarray, *, checked: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Γ, ∂Γ/∂q, q̇ᵀ∂²Γ/∂q²q̇) at one q (n,) along q̇ (n,) for x (3,) → (L,), (L, n), (L,)
        or x (K, 3) → (K, L), (K, L, n), (K, L); no n×n Hessian (see the module docstring).
        ``checked`` is accepted for the evaluator protocol; inputs are always converted."""
        pin, m, d = self._pin, self.model, self.data
        q = np.asarray(q, dtype=np.float64)
        dq = np.asarray(dq, dtype=np.float64)
        xa = np.asarray(x, dtype=np.float64)
        single = xa.ndim == 1
        X = xa.reshape(-1, 3)
        pin.forwardKinematics(m, d, q if self._cfg is None else self._cfg.to_pinocchio(q), dq,
                              np.zeros(m.nv))
        p, jv, _ = self._jacobians(q)
        acc = np.array([pin.getFrameClassicalAcceleration(m, d, f, self._lwa).linear
                        for f in self.fids])  # (L, 3) p̈ at q̈ = 0
        pdot = jv @ dq  # (L, 3)
        r = p[None] - X[:, None]  # (K, L, 3)
        dist = np.maximum(np.linalg.norm(r, axis=-1), 1e-9)
        u = r / dist[..., None]
        g = np.einsum("kla,lan->kln", u, jv)
        ud = np.einsum("kla,la->kl", u, pdot)
        curv = (np.einsum("la,la->l", pdot, pdot)[None] - ud * ud) / dist
        curv += np.einsum("kla,la->kl", u, acc)
        v = dist - self.radii
        if single:
            return v[0], g[0], curv[0]
        return v, g, curv

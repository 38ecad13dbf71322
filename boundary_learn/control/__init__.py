"""Passive DS control with exponential CBFs: the R-CBF-QP of the paper (section IV), torch-free.

Pipeline of one control step (state in, τ out)::

    RobotState (q, q̇, H, C q̇ + G, G, x, J, ∂J/∂q, …)        state.py (PinocchioDynamics fills it)
      → PassiveDSLaw: f(x), F = −D(ẋ − f), τ_ref             ds.py, passive.py
      → Barrier.compute_qp_inequalities: ECBF rows G τ ≤ h     constraints/ (C1–C4, torque limits)
      → RCBFQP: objective, slacks, solve, fallback             qp.py (+ qp_daqp / qp_quadprog)
      → τ, StepDiagnostics                                     diagnostics.py

Only numpy (and, where used, Pinocchio and a QP back-end) are imported; never torch.
"""

from collections.abc import Sequence

import numpy as np

from boundary_learn.control.analytic import SphereJSDF, TanhMLPSCA
from boundary_learn.control.config import ControllerConfig
from boundary_learn.control.constraints import (
    PANDA_TORQUE_LIMITS,
    Barrier,
    BarrierValue,
    Constraint,
    ExternalCollisionBarrier,
    JointAccelerationLimit,
    JointLimitBarrier,
    JointVelocityBarrier,
    SelfCollisionBarrier,
    SingularityBarrier,
    SphereObstacle,
    TorqueLimits,
    TorqueRateLimit,
    manipulability,
)
from boundary_learn.control.diagnostics import FALLBACK_LEVELS, StepDiagnostics
from boundary_learn.control.ds import ConservativeDS, LinearDS
from boundary_learn.control.interfaces import JSDFEvaluator, SCAEvaluator
from boundary_learn.control.passive import (
    DampingBasis,
    PassiveCommand,
    PassiveDSLaw,
    damping_matrix,
    householder_basis,
)
from boundary_learn.control.qp import RCBFQP, QPProblem, build_controller
from boundary_learn.control.qp_solvers import QPResult, QPSolver, available_solvers, make_solver
from boundary_learn.control.state import InvalidStateError, PinocchioDynamics, RobotState

__all__ = [
    "FALLBACK_LEVELS",
    "PANDA_TORQUE_LIMITS",
    "RCBFQP",
    "Barrier",
    "BarrierValue",
    "ConservativeDS",
    "Constraint",
    "ControllerConfig",
    "DampingBasis",
    "ExternalCollisionBarrier",
    "InvalidStateError",
    "JSDFEvaluator",
    "JointAccelerationLimit",
    "JointLimitBarrier",
    "JointVelocityBarrier",
    "LinearDS",
    "PassiveCommand",
    "PassiveDSLaw",
    "PinocchioDynamics",
    "QPProblem",
    "QPResult",
    "QPSolver",
    "RobotState",
    "SCAEvaluator",
    "SelfCollisionBarrier",
    "SingularityBarrier",
    "SphereJSDF",
    "SphereObstacle",
    "StepDiagnostics",
    "TanhMLPSCA",
    "TorqueLimits",
    "TorqueRateLimit",
    "available_solvers",
    "build_controller",
    "damping_matrix",
    "householder_basis",
    "make_solver",
    "manipulability",
    "panda_controller",
]


def panda_controller(
    ds: ConservativeDS,
    *,
    config: ControllerConfig | None = None,
    sca: SCAEvaluator | None = None,
    jsdf: JSDFEvaluator | None = None,
    obstacles: Sequence[SphereObstacle] = (),
    eca_links: Sequence[str] | None = None,
    singularity: bool = True,
    solver: str = "auto",
    velocity_limits: Sequence[float] | np.ndarray | None = None,
    torque_rate_limits: Sequence[float] | np.ndarray | None = None,
    acceleration_limits: Sequence[float] | np.ndarray | None = None,
) -> tuple[PinocchioDynamics, RCBFQP]:
    """The bundled Panda: its :class:`PinocchioDynamics` and an :class:`RCBFQP` with C1 (URDF
    joint limits), C2/C3 if evaluators are given, C4, and the Panda torque limits; the joint
    velocity CBF, torque-rate box and soft acceleration rows when their limits are given
    (rad/s, N·m/s, rad/s² — e.g.
    ``boundary_learn.robot.limits.ArmLimits.panda()``)."""
    dyn = PinocchioDynamics.panda()
    qp = build_controller(
        ds,
        lower=dyn.lower,
        upper=dyn.upper,
        torque_limits=TorqueLimits.panda(),
        config=config,
        joint_names=dyn.joint_names,
        sca=sca,
        jsdf=jsdf,
        obstacles=obstacles,
        eca_links=eca_links,
        singularity=singularity,
        solver=solver,
        velocity_limits=velocity_limits,
        torque_rate_limits=torque_rate_limits,
        acceleration_limits=acceleration_limits,
    )
    return dyn, qp

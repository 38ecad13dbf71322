"""Passive DS control with exponential CBFs: the R-CBF-QP of the paper (section IV), torch-free.

Pipeline of one control step (state in, τ out)::

    RobotState (q, q̇, H, C q̇ + G, G, x, J, ∂J/∂q, …)        state.py (PinocchioDynamics fills it)
      → PassiveDSLaw: f(x), F = −D(ẋ − f), τ_ref             ds.py, passive.py
      → Barrier.evaluate → ecbf_rows: ECBF rows G τ ≤ h      constraints/ (registry, C1–C4, …)
      → RCBFQP: objective, slacks, solve, fallback             qp.py (+ qp_daqp / qp_quadprog)
      → τ, StepDiagnostics                                     diagnostics.py

A controller is assembled from registered constraint names (:func:`build_controller`,
:data:`CONSTRAINTS`, :func:`register_constraint`; see ``docs/constraints.md``), for a robot
profile with :func:`controller_for`. Only numpy (and, where used, Pinocchio and a QP back-end)
are imported; never torch.
"""

from boundary_learn.control.analytic import TanhMLPSCA
from boundary_learn.control.config import ControllerConfig
from boundary_learn.control.constraints import (
    CONSTRAINTS,
    Barrier,
    BarrierValue,
    Constraint,
    ConstraintConfig,
    ConstraintConfigError,
    ConstraintContext,
    ConstraintEntry,
    ExternalCollisionBarrier,
    ExternalCollisionConfig,
    FloorBarrier,
    FloorConfig,
    JointAccelerationConfig,
    JointAccelerationLimit,
    JointLimitBarrier,
    JointLimitsConfig,
    JointVelocityBarrier,
    JointVelocityConfig,
    SelfCollisionBarrier,
    SelfCollisionConfig,
    SingularityBarrier,
    SingularityConfig,
    SphereObstacle,
    TorqueLimits,
    TorqueRateConfig,
    TorqueRateLimit,
    config_from_controller,
    ecbf_rows,
    manipulability,
    param,
    register_constraint,
)
from boundary_learn.control.diagnostics import FALLBACK_LEVELS, StepDiagnostics
from boundary_learn.control.ds import ConservativeDS, LinearDS
from boundary_learn.control.factory import build_controller, controller_for, legacy_constraints
from boundary_learn.control.interfaces import (
    HessianDirectional,
    JSDFEvaluator,
    JSDFHessianEvaluator,
    SCAEvaluator,
    SCAHessianEvaluator,
    as_directional,
    directional_from_hessian,
)
from boundary_learn.control.passive import (
    DampingBasis,
    PassiveCommand,
    PassiveDSLaw,
    damping_matrix,
    householder_basis,
)
from boundary_learn.control.qp import RCBFQP, QPProblem
from boundary_learn.control.qp_solvers import QPResult, QPSolver, available_solvers, make_solver
from boundary_learn.control.sphere_jsdf import SphereJSDF
from boundary_learn.control.state import InvalidStateError, PinocchioDynamics, RobotState

__all__ = [
    "CONSTRAINTS",
    "FALLBACK_LEVELS",
    "RCBFQP",
    "Barrier",
    "BarrierValue",
    "ConservativeDS",
    "Constraint",
    "ConstraintConfig",
    "ConstraintConfigError",
    "ConstraintContext",
    "ConstraintEntry",
    "ControllerConfig",
    "DampingBasis",
    "ExternalCollisionBarrier",
    "ExternalCollisionConfig",
    "FloorBarrier",
    "FloorConfig",
    "HessianDirectional",
    "InvalidStateError",
    "JSDFEvaluator",
    "JSDFHessianEvaluator",
    "JointAccelerationConfig",
    "JointAccelerationLimit",
    "JointLimitBarrier",
    "JointLimitsConfig",
    "JointVelocityBarrier",
    "JointVelocityConfig",
    "LinearDS",
    "PassiveCommand",
    "PassiveDSLaw",
    "PinocchioDynamics",
    "QPProblem",
    "QPResult",
    "QPSolver",
    "RobotState",
    "SCAEvaluator",
    "SCAHessianEvaluator",
    "SelfCollisionBarrier",
    "SelfCollisionConfig",
    "SingularityBarrier",
    "SingularityConfig",
    "SphereJSDF",
    "SphereObstacle",
    "StepDiagnostics",
    "TanhMLPSCA",
    "TorqueLimits",
    "TorqueRateConfig",
    "TorqueRateLimit",
    "as_directional",
    "available_solvers",
    "build_controller",
    "config_from_controller",
    "controller_for",
    "damping_matrix",
    "directional_from_hessian",
    "ecbf_rows",
    "householder_basis",
    "legacy_constraints",
    "make_solver",
    "manipulability",
    "param",
    "register_constraint",
]

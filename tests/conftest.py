"""Shared fixtures. Everything seeded; robot models built once per session."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

#: The bundled arms robot-dependent tests are parametrised over.
ARMS = ("panda", "ur5")


def home_pose(name: str) -> list[float]:
    """The home pose (rad) of bundled robot ``name``, from its profile."""
    from boundary_learn.robot.profile import RobotProfile

    home = RobotProfile.bundled(name).home
    assert home is not None, f"profile {name} has no home pose"
    return list(home)


# Pinned Panda configurations (rad), verified against exact geometry (see test_labeler.py).
PANDA_COLLIDING = {
    ("panda_link0", "panda_link5"): [0.07, -1.66, 2.9, -2.99, 0.53, 0.95, -1.84],
    ("panda_link1", "panda_link5"): [-1.18, 1.66, 0.05, -3.0, -1.71, 1.27, 1.9],
    ("panda_hand", "panda_link0"): [-2.02, 1.74, 0.72, -3.04, -1.37, 0.14, 2.86],
    ("panda_hand", "panda_link2"): [-1.58, 0.14, 0.73, -2.94, -0.25, 0.46, 1.33],
    ("panda_link2", "panda_link7"): [0.6, -1.2, 2.29, -3.04, -0.04, 0.04, -1.19],
    ("panda_leftfinger", "panda_link0"): [-2.39, -1.72, -2.28, -2.45, -0.9, 0.85, -2.29],
}
PANDA_FREE = [
    home_pose("panda"),
    [1.77, 1.09, 0.09, -2.21, -2.58, 1.43, -0.53],
    [-2.63, -1.59, 2.89, -1.11, -1.54, 1.62, 2.75],
    [-1.32, 1.34, -2.53, -1.03, 2.14, 0.84, 2.29],
]


def assert_same_in_threads(fn: Callable[..., Sequence[Any]], cases: list[tuple[Any, ...]],
                           repeats: int = 10, n_threads: int = 3) -> None:
    """``fn(*case)`` from several threads at once returns exactly what it returned alone."""
    want = [fn(*c) for c in cases]
    errors: list[BaseException] = []

    def work() -> None:
        try:
            for _ in range(repeats):
                for c, w in zip(cases, want, strict=True):
                    for a, b in zip(fn(*c), w, strict=True):
                        np.testing.assert_array_equal(a, b)
        except BaseException as e:  # reported below
            errors.append(e)

    threads = [threading.Thread(target=work) for _ in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[0]


@pytest.fixture(scope="session")
def panda():
    from boundary_learn.robot import RobotModel

    return RobotModel.from_preset("panda")


@pytest.fixture(scope="session")
def ur5():
    from boundary_learn.robot import RobotModel

    return RobotModel.from_preset("ur5")


@pytest.fixture(scope="session", params=ARMS)
def arm(request):
    """(profile, robot) of each bundled arm in :data:`ARMS` (session-scoped, parametrised)."""
    from boundary_learn.robot.profile import RobotProfile

    prof = RobotProfile.bundled(request.param)
    return prof, prof.robot()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# ---------------------------------------------------------------- the controller tests' arms
@pytest.fixture(scope="module", params=("panda", "ur5"))
def a(request: pytest.FixtureRequest) -> Any:
    """The arm a robot-dependent controller test runs on (``control_arms.Arm``), once per robot
    of ``control_arms.ROBOTS``; module scope, as each test module had it."""
    from control_arms import ROBOTS, arm

    assert request.param in ROBOTS
    return arm(request.param)


@pytest.fixture(scope="module")
def dyn(a: Any) -> Any:
    """That arm's :class:`~boundary_learn.control.PinocchioDynamics`."""
    return a.dyn

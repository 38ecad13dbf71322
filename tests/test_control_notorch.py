"""``boundary_learn.control`` imports and runs a full control step with torch blocked."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from control_arms import ROBOTS


@pytest.mark.parametrize("name", ROBOTS)
def test_control_runs_without_torch(name: str) -> None:
    code = textwrap.dedent(
        f"""
        import sys
        sys.modules["torch"] = None  # any `import torch` now raises ImportError
        import numpy as np
        import boundary_learn.control as c
        import boundary_learn.control.qp_daqp, boundary_learn.control.qp_quadprog
        from boundary_learn.robot.profile import RobotProfile
        prof = RobotProfile.bundled({name!r})
        robot = prof.robot()
        home = prof.home_q(robot)
        dyn = c.PinocchioDynamics.from_robot(robot)
        sca = c.TanhMLPSCA.random(dyn.joint_names, value_at=home, value=5.0)
        jsdf = c.SphereJSDF.for_profile(prof, dyn.model)
        x = dyn.compute(home, np.zeros(dyn.n)).x
        dyn, qp = c.controller_for(prof, c.LinearDS(x + [0.05, 0.0, 0.0]), robot=robot,
                                   sca=sca, jsdf=jsdf, obstacles=[(x + [0.3, 0.3, 0.3], 0.1)])
        tau, diag = qp.step(dyn.compute(home, np.zeros(dyn.n)))
        assert np.isfinite(tau).all() and diag.fallback_level == 0
        assert sys.modules["torch"] is None
        assert not [m for m in sys.modules if m.startswith("torch.")]
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")

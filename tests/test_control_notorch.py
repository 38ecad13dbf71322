"""``boundary_learn.control`` imports and runs a full control step with torch blocked."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_control_runs_without_torch() -> None:
    code = textwrap.dedent(
        """
        import sys
        sys.modules["torch"] = None  # any `import torch` now raises ImportError
        import numpy as np
        import boundary_learn.control as c
        import boundary_learn.control.qp_daqp, boundary_learn.control.qp_quadprog
        dyn = c.PinocchioDynamics.panda()
        sca = c.TanhMLPSCA.random(dyn.joint_names)
        jsdf = c.SphereJSDF(dyn.model)
        dyn, qp = c.panda_controller(c.LinearDS([0.4, 0.0, 0.4]), sca=sca, jsdf=jsdf,
                                     obstacles=[([0.5, 0.0, 0.5], 0.1)])
        q = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])
        tau, diag = qp.step(dyn.compute(q, np.zeros(7)))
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

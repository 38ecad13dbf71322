"""Optional offscreen rendering of a logged run as a GIF (MuJoCo ``Renderer``; headless machines
need ``MUJOCO_GL=egl`` or ``osmesa``). Frames are replayed from the logged joint positions."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from boundary_learn.errors import BoundaryLearnError
from boundary_learn.simulation.mjcf import load_mujoco_model
from boundary_learn.simulation.runner import SimulationResult

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel

__all__ = ["RenderError", "render_gif"]


class RenderError(BoundaryLearnError):
    """Offscreen rendering is not available (no GL context)."""


def render_gif(result: SimulationResult, robot: RobotModel, path: str | Path, *,
               fps: float = 25.0, size: tuple[int, int] = (320, 240)) -> Path:
    """Write ``path`` (GIF) replaying ``result.log["q"]`` at ``fps`` frames per simulated second.

    Raises :class:`RenderError` if MuJoCo cannot open an offscreen context. ``MUJOCO_GL`` must
    be set before MuJoCo is first imported in the process (it is defaulted to ``egl`` here, which
    helps only if nothing imported MuJoCo yet; the CLI sets it up front).
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco
    from PIL import Image

    model = load_mujoco_model(robot, result.scenario.obstacles)
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, size[1], size[0])
    except Exception as e:  # GL back-ends raise various types
        raise RenderError(f"offscreen rendering unavailable ({e}); set MUJOCO_GL=egl or "
                          "osmesa, or run without --gif") from e
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (0.1, -0.1, 0.4)
    cam.distance, cam.azimuth, cam.elevation = 1.7, 135.0, -20.0
    t, Q = result.log["t"], result.log["q"]
    frames = []
    next_t = 0.0
    for tk, q in zip(t, Q, strict=True):
        if tk + 1e-9 < next_t:
            continue
        next_t += 1.0 / fps
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        renderer.update_scene(data, cam)
        frames.append(Image.fromarray(np.asarray(renderer.render())))
    renderer.close()
    out = Path(path)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=int(1000 / fps),
                   loop=0)
    return out

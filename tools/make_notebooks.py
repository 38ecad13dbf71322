"""Regenerate the notebooks in notebooks/ from the cell sources below (outputs are not stored;
the test suite executes every notebook with BL_NOTEBOOK_SMALL=1)."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent.parent / "notebooks"

SETUP = """import os, tempfile
from pathlib import Path
import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
SMALL = os.environ.get("BL_NOTEBOOK_SMALL", "0") == "1"   # the test suite runs small settings
WORK = Path(tempfile.mkdtemp(prefix="bl_nb_"))
REPO = Path(os.environ.get("BL_REPO", Path.cwd().parent if Path.cwd().name == "notebooks" else Path.cwd()))
MODELS = REPO / "models"
print("working in", WORK)"""

NB = {
    "01_robot_and_self_collision.ipynb": [
        new_markdown_cell("# 1 · Robot geometry and exact self-collision data\n\n"
                          "The Franka Panda from `example-robot-data`, its allowed link pairs, "
                          "exact python-fcl labels and the two samplers."),
        new_code_cell(SETUP),
        new_code_cell("""from boundary_learn.robot import RobotModel
robot = RobotModel.from_preset("panda")
print(robot.joint_names)
print("limits (rad):", np.round(robot.lower, 4), np.round(robot.upper, 4))
print(len(robot.collision_links), "collision links,", len(robot.allowed_pairs), "allowed pairs")"""),
        new_code_cell("""from boundary_learn.sampling import SelfCollisionLabeler
mesh, convex = SelfCollisionLabeler(robot, "mesh"), SelfCollisionLabeler(robot, "convex")
q = robot.sample_uniform(np.random.default_rng(0), 2000 if SMALL else 20000)
collided = mesh.collided(q)
d = convex.min_distance(q[:1000])
print(f"uniform configurations in self-collision: {100 * collided.mean():.2f} %")
print("mesh and convex labels agree:", (collided[:1000] == (d < 0)).mean())"""),
        new_code_cell("""from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
from boundary_learn import load_dataset
cfg = SelfCollisionSamplerConfig(n=2000 if SMALL else 20000, strategy="boundary", shard_size=1000)
summary = sample_self_collision(robot, cfg, WORK / "boundary", workers=1)
ds = load_dataset(WORK / "boundary", robot=robot)
print(summary["distance_bands"])
plt.hist(np.clip(ds.min_distance * 100, -5, 15), bins=80)
plt.xlabel("signed min self distance [cm]"); plt.ylabel("configurations")
plt.title("boundary-focused samples: balanced, most free ones within 5 cm");"""),
    ],
    "02_train_sca.ipynb": [
        new_markdown_cell("# 2 · Training and evaluating the self-collision boundary Γ_SCA(q)\n\n"
                          "A small run end to end, then the shipped model's metrics."),
        new_code_cell(SETUP),
        new_code_cell("""from boundary_learn.robot import RobotModel
from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
robot = RobotModel.from_preset("panda")
n = 3000 if SMALL else 100_000
sample_self_collision(robot, SelfCollisionSamplerConfig(n=n, strategy="boundary", shard_size=n // 2), WORK / "train", workers=2)
sample_self_collision(robot, SelfCollisionSamplerConfig(n=n, strategy="uniform", distances=True, seed=1, shard_size=n), WORK / "uniform")
sample_self_collision(robot, SelfCollisionSamplerConfig(n=n // 2, strategy="boundary", seed=2, shard_size=n // 2), WORK / "near")"""),
        new_code_cell("""from boundary_learn.training.sca import SCATrainConfig, train_sca, describe
from boundary_learn.training.loop import LoopConfig
cfg = SCATrainConfig(hidden=(80, 50, 30, 10), loop=LoopConfig(epochs=5 if SMALL else 60, batch_size=512, device="cpu"))
r = train_sca(WORK / "train", WORK / "sca.npz", cfg, uniform_test=WORK / "uniform", near_test=WORK / "near")
print(describe(r["metrics"]))"""),
        new_code_cell("""from boundary_learn import load_model
m = load_model(WORK / "sca.npz", robot=robot)          # numpy only: value, gradient, Hessian
v, g, H = m.evaluate(np.zeros(7) + [0, 0, 0, -1.5, 0, 1.5, 0])
print(f"Γ = {v:.3f}", "\\n∇Γ =", np.round(g, 3), "\\nHessian symmetric:", np.allclose(H, H.T))
# what an exponential CBF needs per control step: Γ, ∇Γ and q̇ᵀ∇²Γq̇, without the Hessian
dq = np.full(7, 0.3)
v2, g2, c = m.evaluate_directional(np.zeros(7) + [0, 0, 0, -1.5, 0, 1.5, 0], dq)
print("q̇ᵀ∇²Γq̇ =", round(c, 6), "= from the Hessian:", np.isclose(c, dq @ H @ dq))"""),
        new_code_cell("""shipped = MODELS / "panda_sca.npz"
if shipped.exists():
    ms = load_model(shipped, robot=robot)
    print(describe(ms.metrics))
else:
    print("no shipped model at", shipped)"""),
    ],
    "03_jsdf.ipynb": [
        new_markdown_cell("# 3 · Joint-space signed distance fields Γᵢ(q, x)\n\n"
                          "Exact data from the link meshes, and the shipped structured model "
                          "(per-link SDF networks composed with exact forward kinematics)."),
        new_code_cell(SETUP),
        new_code_cell("""from boundary_learn.robot import RobotModel
from boundary_learn.sampling.jsdf import JsdfSamplerConfig, sample_jsdf
from boundary_learn import load_dataset
robot = RobotModel.from_preset("panda")
s = sample_jsdf(robot, JsdfSamplerConfig(configs=6 if SMALL else 50, points_per_config=900, configs_per_shard=3), WORK / "jsdf", workers=1)
ds = load_dataset(WORK / "jsdf")
print(ds.link_names, ds.distances.shape, f"{s['distances_per_second']:,.0f} point-link distances/s")"""),
        new_code_cell("""from boundary_learn import load_model
path = MODELS / "panda_jsdf.npz"
if path.exists():
    m = load_model(path, robot=robot)
    pred = m.value(ds.q, ds.points)
    err = np.abs(pred - ds.distances) * 100
    near = np.abs(ds.distances) < 0.10
    for i, name in enumerate(m.link_names):
        print(f"{name:>12}: mean |error| near surface {err[near[:, i], i].mean():.3f} cm, max {err[:, i].max():.2f} cm")
    v, g, H = m.evaluate(ds.q[0], ds.points[0])
    print("per-link ∂Γ/∂q shape", g.shape, "Hessian shape", H.shape)
    dq = np.full(7, 0.3)  # the controller's path: curvature q̇ᵀ∂²Γᵢ/∂q²q̇ per link, no Hessians
    v2, g2, c = m.evaluate_directional(ds.q[0], dq, ds.points[0])
    print("directional = Hessian form:", np.allclose(c, np.einsum("lij,i,j->l", H, dq, dq)))
else:
    print("no shipped model at", path)"""),
        new_code_cell("""# A slice: distance from the hand body over a plane through the end effector.
if path.exists():
    q0 = np.array([0, -0.3, 0, -2.2, 0, 2.0, 0.8])
    xs = np.linspace(-0.6, 0.8, 60); zs = np.linspace(0.0, 1.2, 60)
    X = np.array([[x, 0.0, z] for z in zs for x in xs])
    v = m.value(np.repeat(q0[None], len(X), 0), X).min(axis=1).reshape(len(zs), len(xs))
    plt.contourf(xs, zs, v, levels=30); plt.colorbar(label="min over links Γᵢ [m]")
    plt.contour(xs, zs, v, levels=[0], colors="w"); plt.xlabel("x [m]"); plt.ylabel("z [m]")
    plt.title("learned JSDF, y = 0 slice");"""),
    ],
    "04_controller.ipynb": [
        new_markdown_cell("# 4 · The passive ECBF-QP controller in one scenario\n\n"
                          "The paper's SCA + joint-limit experiment: the attractor x* = [0, 0, 0.3] m "
                          "lies inside the robot, so without the self-collision constraint the links "
                          "collide. MuJoCo plant, 1 kHz R-CBF-QP on the Pinocchio model, ground truth "
                          "from exact geometry."),
        new_code_cell(SETUP),
        new_code_cell("""from boundary_learn.simulation import get_scenario, simulate
sc = get_scenario("sca-jl")
from dataclasses import replace
sc = replace(sc, duration_s=0.8 if SMALL else sc.duration_s)
on = simulate(sc, model_dir=MODELS)
off = simulate(sc.without_constraints(), model_dir=MODELS)
for name, r in (("with C2", on), ("without C2", off)):
    m = r.metrics
    print(f"{name:>11}: true min self distance {100 * m['true_min_self_distance_m']:.2f} cm, "
          f"min joint-limit margin {m['min_joint_limit_margin_rad']:.3f} rad, "
          f"control step median {m['control_step_median_us']:.0f} µs")"""),
        new_code_cell("""fig, ax = plt.subplots(figsize=(7, 3.5))
for name, r in (("with C2", on), ("without C2", off)):
    ax.plot(r.log["t"], 100 * r.log["self_distance"], label=name)
ax.axhline(0, color="k", lw=0.8); ax.set_xlabel("t [s]"); ax.set_ylabel("true min self distance [cm]")
ax.legend(); ax.set_title("sca-jl: exact-geometry self distance");"""),
    ],
}


def main() -> None:
    HERE.mkdir(exist_ok=True)
    for name, cells in NB.items():
        nb = new_notebook(cells=cells)
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                     "language": "python"}
        nbformat.write(nb, HERE / name)
        print("wrote", HERE / name)


if __name__ == "__main__":
    main()

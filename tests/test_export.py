"""Closed-form evaluators vs torch autograd (float64) and finite differences; model files."""

from __future__ import annotations

import itertools
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from boundary_learn import load_model
from boundary_learn.errors import RobotMismatchError
from boundary_learn.export.evaluators import SCAModel, mlp_to_arrays
from boundary_learn.export.jsdf import MonolithicJSDF, StructuredJSDF, structured_arrays
from boundary_learn.export.modelfile import ModelFileError, read_model_file, write_model_file
from boundary_learn.export.tanh_core import MLPWeights, mlp_evaluate

JSDF_LINKS = [f"panda_link{i}" for i in range(8)] + ["panda_hand"]


def _torch_layers(widths, seed):
    g = torch.Generator().manual_seed(seed)
    layers = []
    for a, b in itertools.pairwise(widths):
        w = torch.randn(b, a, generator=g, dtype=torch.float64) * (1.5 / np.sqrt(a))
        bias = torch.randn(b, generator=g, dtype=torch.float64) * 0.3
        layers.append((w, bias))
    return layers


def _torch_mlp(layers, x):
    for w, b in layers[:-1]:
        x = torch.tanh(x @ w.T + b)
    w, b = layers[-1]
    return x @ w.T + b


def _weights(layers) -> MLPWeights:
    return MLPWeights(tuple(w.numpy() for w, _ in layers), tuple(b.numpy() for _, b in layers))


def test_mlp_matches_autograd_float64():
    layers = _torch_layers([7, 80, 50, 30, 10, 2], seed=0)
    net = _weights(layers)
    u = np.random.default_rng(0).standard_normal((6, 7))
    y, g, h = mlp_evaluate(net, u)
    assert g is not None and h is not None
    for b in range(len(u)):
        x = torch.tensor(u[b])
        np.testing.assert_allclose(_torch_mlp(layers, x).numpy(), y[b], rtol=1e-13)
        jac = torch.autograd.functional.jacobian(lambda z: _torch_mlp(layers, z), x).numpy()
        np.testing.assert_allclose(g[b], jac, rtol=1e-10, atol=1e-13)
        for o in range(2):
            ht = torch.autograd.functional.hessian(lambda z, o=o: _torch_mlp(layers, z)[o], x)
            np.testing.assert_allclose(h[b, o], ht.numpy(), rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(h[b, o], h[b, o].T, atol=1e-14)


def _torch_tree_fk(tree, q, links):
    """Torch float64 FK of our KinematicTree (same constants; for autograd reference)."""
    vals = torch.tensor(tree.offset, dtype=torch.float64).clone().expand(1, -1).clone()[0]
    world = [torch.eye(4, dtype=torch.float64)]
    for i in range(1, tree.n_links):
        qi = tree.q_index[i]
        th = vals[i] + (q[qi] if qi >= 0 else 0.0)
        t = world[tree.parent[i]] @ torch.tensor(tree.origin[i])
        if tree.joint_type[i] == 1:
            ax = torch.tensor(tree.axis[i])
            k = torch.zeros(3, 3, dtype=torch.float64)
            k[0, 1], k[0, 2], k[1, 2] = -ax[2], ax[1], -ax[0]
            k = k - k.T
            r = torch.eye(3, dtype=torch.float64) + torch.sin(th) * k + (1 - torch.cos(th)) * k @ k
            m = torch.eye(4, dtype=torch.float64)
            m = torch.cat([torch.cat([r, torch.zeros(3, 1, dtype=torch.float64)], 1),
                           m[3:]], 0)
            t = t @ m
        world.append(t)
    return torch.stack([world[tree.link_index(n)] for n in links])


def _meta_for(robot, kind, **kw):
    return {"kind": kind, "robot": robot.identity(), "metrics": {}, **kw}


@pytest.fixture(scope="module")
def sca_model(panda):
    layers = _torch_layers([7, 40, 30, 1], seed=1)
    return SCAModel(_meta_for(panda, "sca", form="distance"), _weights(layers)), layers


def test_sca_single_batched_fd(sca_model, panda):
    m, _ = sca_model
    q = panda.sample_uniform(np.random.default_rng(1), 12)
    v, g, h = m.evaluate(q)
    assert v.shape == (12,) and g.shape == (12, 7) and h.shape == (12, 7, 7)
    for k in range(12):
        vk, gk, hk = m.evaluate(q[k])
        assert isinstance(vk, float) and gk.shape == (7,)
        np.testing.assert_allclose([vk], [v[k]], rtol=1e-14)
        np.testing.assert_allclose(hk, h[k], rtol=1e-13, atol=1e-15)
    eps = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = eps
        fd = (m.value(q + dq) - m.value(q - dq)) / (2 * eps)
        np.testing.assert_allclose(fd, g[:, j], rtol=1e-6, atol=1e-8)
        fdh = (m.gradient(q + dq) - m.gradient(q - dq)) / (2 * eps)
        np.testing.assert_allclose(fdh, h[:, :, j], rtol=1e-5, atol=1e-7)


def _structured(panda, seed=3):
    nets, torch_nets = [], []
    for i in range(len(JSDF_LINKS)):
        layers = _torch_layers([3, 24, 24, 1], seed=seed + i)
        torch_nets.append(layers)
        nets.append(_weights(layers))
    meta = _meta_for(panda, "jsdf", form="structured", link_names=JSDF_LINKS)
    return StructuredJSDF(meta, panda.tree, nets), torch_nets


@pytest.mark.parametrize("fk", ["tree", "pytorch_kinematics"])
def test_structured_jsdf_vs_autograd(panda, fk):
    """Exact agreement with autograd through the same FK; 1e-6 through pytorch-kinematics
    (an independent FK whose URDF constants are parsed in float32). pytorch-kinematics' FK does
    not give correct second derivatives under double autograd (seen: wrong Hessians even for a
    link moved by one joint), so the Hessian is compared only through the tree FK; finite
    differences check it independently below."""
    m, tnets = _structured(panda)
    rng = np.random.default_rng(4)
    q = panda.sample_uniform(rng, 3)
    x = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.2], size=(3, 3))
    v, g, h = m.evaluate(q, x)
    gx = m.gradient_x(q, x)
    for b in range(3):
        xt = torch.tensor(x[b])

        def f(qq, xx=xt):
            if fk == "tree":
                tf = _torch_tree_fk(panda.tree, qq, JSDF_LINKS)
            else:
                tf = panda.fk_torch(qq[None], links=JSDF_LINKS)[0]
            outs = []
            for i, layers in enumerate(tnets):
                p = tf[i, :3, :3].T @ (xx - tf[i, :3, 3])
                outs.append(_torch_mlp(layers, p)[0])
            return torch.stack(outs)

        qt = torch.tensor(q[b])
        rtol, atol = (1e-10, 1e-12) if fk == "tree" else (1e-5, 1e-6)
        np.testing.assert_allclose(f(qt).numpy(), v[b], rtol=rtol, atol=atol)
        jac = torch.autograd.functional.jacobian(f, qt).numpy()
        np.testing.assert_allclose(g[b], jac, rtol=rtol, atol=atol)
        for i in range(len(JSDF_LINKS) if fk == "tree" else 0):
            ht = torch.autograd.functional.hessian(lambda z, i=i: f(z)[i], qt).numpy()
            np.testing.assert_allclose(h[b, i], ht, rtol=rtol, atol=atol)
        jx = torch.autograd.functional.jacobian(lambda z, qt=qt: f(qt, z), xt).numpy()
        np.testing.assert_allclose(gx[b], jx, rtol=rtol, atol=atol)
    # Links only depend on the joints of their own chain.
    assert np.all(g[:, 0] == 0) and np.all(g[:, 3, 3:] == 0)


def test_structured_jsdf_finite_differences_and_batching(panda):
    m, _ = _structured(panda, seed=9)
    rng = np.random.default_rng(5)
    q = panda.sample_uniform(rng, 8)
    x = rng.uniform(-0.6, 0.9, size=(8, 3))
    v, g, h = m.evaluate(q, x)
    eps = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = eps
        np.testing.assert_allclose((m.value(q + dq, x) - m.value(q - dq, x)) / (2 * eps),
                                   g[..., j], rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose((m.gradient(q + dq, x) - m.gradient(q - dq, x)) / (2 * eps),
                                   h[..., j], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(h, np.swapaxes(h, -1, -2), atol=1e-12)
    for k in range(8):
        vk, gk, hk = m.evaluate(q[k], x[k])
        np.testing.assert_allclose(vk, v[k], atol=1e-14)
        np.testing.assert_allclose(gk, g[k], atol=1e-13)
        np.testing.assert_allclose(hk, h[k], atol=1e-12)


def test_monolithic_jsdf_vs_autograd(panda):
    layers = _torch_layers([17, 32, 32, 9], seed=11)
    m = MonolithicJSDF(_meta_for(panda, "jsdf", form="monolithic", link_names=JSDF_LINKS),
                       _weights(layers))
    rng = np.random.default_rng(6)
    q = panda.sample_uniform(rng, 3)
    x = rng.uniform(-0.5, 0.5, size=(3, 3))
    v, g, h = m.evaluate(q, x)
    assert v.shape == (3, 9)

    def f(qq, xx):
        return _torch_mlp(layers, torch.cat([torch.sin(qq), torch.cos(qq), xx]))

    for b in range(3):
        qt, xt = torch.tensor(q[b]), torch.tensor(x[b])
        jac = torch.autograd.functional.jacobian(lambda z, xt=xt: f(z, xt), qt).numpy()
        np.testing.assert_allclose(g[b], jac, rtol=1e-10, atol=1e-12)
        for i in range(9):
            ht = torch.autograd.functional.hessian(
                lambda z, i=i, xt=xt: f(z, xt)[i], qt
            ).numpy()
            np.testing.assert_allclose(h[b, i], ht, rtol=1e-9, atol=1e-11)


def test_model_file_round_trip_and_rejections(panda, ur5, tmp_path, sca_model):
    m, _ = sca_model
    p = write_model_file(tmp_path / "m.npz", mlp_to_arrays(m.net),
                         _meta_for(panda, "sca", form="distance"))
    loaded = load_model(p, robot=panda)
    q = panda.sample_uniform(np.random.default_rng(2), 5)
    np.testing.assert_array_equal(loaded.value(q), m.value(q))
    with pytest.raises(RobotMismatchError, match="trained for robot 'panda'"):
        load_model(p, robot=ur5)
    with pytest.raises(RobotMismatchError, match="joint order"):
        load_model(p, joint_names=list(reversed(panda.joint_names)))
    # Tampered weights: flip one byte inside the zip (uncompressed npz).
    raw = bytearray(p.read_bytes())
    at = raw.find(np.asarray(m.net.weights[0]).tobytes()[:16])
    assert at > 0
    raw[at + 3] ^= 0x01
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(ModelFileError):
        load_model(bad)
    # Truncated file, not a model, missing file.
    (tmp_path / "trunc.npz").write_bytes(p.read_bytes()[:500])
    with pytest.raises(ModelFileError):
        load_model(tmp_path / "trunc.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(ModelFileError, match="no metadata"):
        load_model(tmp_path / "plain.npz")
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "none.npz")


def test_metadata_edit_is_rejected(panda, tmp_path, sca_model):
    m, _ = sca_model
    p = write_model_file(tmp_path / "m.npz", mlp_to_arrays(m.net),
                         _meta_for(panda, "sca", form="distance"))
    meta, arrays = read_model_file(p)
    meta["robot"]["joint_names"] = list(reversed(meta["robot"]["joint_names"]))
    blob = np.frombuffer(__import__("json").dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "edited.npz", __meta__=blob, **arrays)
    with pytest.raises(ModelFileError, match="checksum"):
        load_model(tmp_path / "edited.npz")


def test_structured_file_round_trip(panda, tmp_path):
    m, _ = _structured(panda)
    p = write_model_file(tmp_path / "j.npz", structured_arrays(panda.tree, m.nets), m.meta | {
        "kinematics": {"link_names": list(panda.tree.link_names),
                       "joint_names": list(panda.tree.joint_names)}})
    loaded = load_model(p, robot=panda)
    q = panda.sample_uniform(np.random.default_rng(3), 4)
    x = np.full((4, 3), 0.3)
    np.testing.assert_array_equal(loaded.value(q, x), m.value(q, x))


def test_export_imports_without_torch(tmp_path, sca_model, panda):
    m, _ = sca_model
    p = write_model_file(tmp_path / "m.npz", mlp_to_arrays(m.net),
                         _meta_for(panda, "sca", form="distance"))
    code = textwrap.dedent(f"""
        import sys
        sys.modules["torch"] = None  # any import of torch now fails
        import numpy as np
        from boundary_learn import load_model
        import boundary_learn.export, boundary_learn.export.jsdf
        m = load_model({str(p)!r})
        v, g, h = m.evaluate(np.zeros(7) - 0.1)
        assert h.shape == (7, 7)
        assert "torch" not in [k for k, v in sys.modules.items() if v is not None]
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "ok" in r.stdout


def test_bad_inputs(sca_model, panda):
    m, _ = sca_model
    with pytest.raises(ValueError, match="shape"):
        m.value(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        m.value(np.full(7, np.nan))
    j, _ = _structured(panda)
    with pytest.raises(ValueError, match="x must have shape"):
        j.value(np.zeros(7), np.zeros(2))


def test_structured_with_far_field_base_vs_autograd(panda):
    from boundary_learn.bench.evaluator import torch_structured

    m0, _ = _structured(panda, seed=21)
    rng = np.random.default_rng(8)
    base = np.column_stack([rng.uniform(-0.05, 0.05, (9, 3)), np.full(9, 0.05),
                            rng.uniform(0.03, 0.1, 9)])
    m = StructuredJSDF(m0.meta, panda.tree, m0.nets, base=base)
    f = torch_structured(m, torch.float64)
    q = panda.sample_uniform(rng, 2)
    x = rng.uniform(-0.5, 0.8, size=(2, 3))
    v, g, h = m.evaluate(q, x)
    gx = m.gradient_x(q, x)
    for b in range(2):
        qt, xt = torch.tensor(q[b]), torch.tensor(x[b])
        np.testing.assert_allclose(f(qt, xt).numpy(), v[b], rtol=1e-11, atol=1e-12)
        jac = torch.autograd.functional.jacobian(lambda z, xt=xt: f(z, xt), qt).numpy()
        np.testing.assert_allclose(g[b], jac, rtol=1e-10, atol=1e-12)
        hs = torch.autograd.functional.jacobian(
            lambda z, xt=xt: torch.autograd.functional.jacobian(
                lambda zz: f(zz, xt), z, create_graph=True), qt).numpy()
        np.testing.assert_allclose(h[b], hs, rtol=1e-10, atol=1e-11)
        jx = torch.autograd.functional.jacobian(lambda z, qt=qt: f(qt, z), xt).numpy()
        np.testing.assert_allclose(gx[b], jx, rtol=1e-10, atol=1e-12)
    # The stacked (vectorised) path equals the per-network loop.
    loop = StructuredJSDF(m0.meta, panda.tree, m0.nets, base=base)
    loop.stacked = None
    for a, b_ in zip(loop.evaluate(q, x), (v, g, h), strict=True):
        np.testing.assert_allclose(a, b_, rtol=1e-12, atol=1e-13)


def test_bench_evaluator_reports_directional_paths() -> None:
    from pathlib import Path

    from boundary_learn.bench.evaluator import run

    models = Path(__file__).resolve().parents[1] / "models"
    res = run(load_model(models / "panda_sca_paper_arch.npz"),
              load_model(models / "panda_jsdf_compact.npz"), batch=50, repeats=10)
    for key in ("sca_directional_vs_autograd", "jsdf_directional_vs_autograd",
                "sca_single_vs_autograd", "jsdf_single_vs_autograd"):
        assert res["ratios"][key] > 0
    assert res["sca_directional_ours_us"] > 0 and res["jsdf_directional_ours_us"] > 0


EXPORT_DIR = Path(__file__).resolve().parents[1] / "boundary_learn" / "export"
EXPORT_MODULES = sorted(p.stem for p in EXPORT_DIR.glob("*.py") if p.stem != "__init__")


def _export_imports(path: Path) -> set[str]:
    """Export modules (``__init__`` for the package itself) that ``path`` imports anywhere —
    at module level or inside functions."""
    import ast

    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module + "." + a.name for a in node.names] + [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            if name == "boundary_learn.export":
                out.add("__init__")
            elif name.startswith("boundary_learn.export."):
                mod = name.split(".")[2]
                if mod in EXPORT_MODULES:
                    out.add(mod)
    return out


def test_export_import_graph_is_acyclic() -> None:
    """No import cycle among the export modules, lazy (function-level) imports included: the
    shared pieces live in export.base and export.tanh_core, so jsdf/svm never import evaluators."""
    graph = {m: _export_imports(EXPORT_DIR / f"{m}.py") - {m} for m in EXPORT_MODULES}
    graph["__init__"] = _export_imports(EXPORT_DIR / "__init__.py")
    assert "evaluators" not in graph["jsdf"] and "evaluators" not in graph["svm"]
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        if state.get(m) == 1:
            raise AssertionError(f"import cycle: {' -> '.join([*path, m])}")
        if state.get(m) == 2:
            return
        state[m] = 1
        for d in sorted(graph[m]):
            visit(d, [*path, m])
        state[m] = 2

    for m in graph:
        visit(m, [])


def test_export_modules_import_in_both_orders() -> None:
    """Every export module imports first in a fresh interpreter, with the others after it in
    both orders (two interpreters; inside each, the export package is dropped from
    sys.modules between trials so every trial re-executes the modules from scratch)."""
    script = textwrap.dedent("""
        import importlib, sys
        mods = sys.argv[1].split(",")
        for first in mods:
            for k in [k for k in sys.modules if k.startswith("boundary_learn.export")]:
                del sys.modules[k]
            importlib.import_module("boundary_learn.export." + first)
            for m in mods:
                importlib.import_module("boundary_learn.export." + m)
        print("ok", len(mods))
    """)
    for order in (EXPORT_MODULES, EXPORT_MODULES[::-1]):
        r = subprocess.run([sys.executable, "-c", script, ",".join(order)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and r.stdout.split() == ["ok", str(len(order))], r.stderr

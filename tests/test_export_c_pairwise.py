"""Generated C of the pairwise SCA form (``sca_pairwise``) vs its numpy evaluator.

The generated code is compiled with the system C compiler during the test run and compared with
:class:`~boundary_learn.export.pairwise.PairwiseSCAModel` on seeded random configurations of the
trained range: value and gradient on 10 000, the directional triple (Γ, ∇Γ, q̇ᵀ∇²Γq̇) on 2 000 and
the Hessian on 200 (the numpy reference is the slow side: ≈ 0.45 ms per directional call and
≈ 9 ms per Hessian on the Panda; the ``slow`` test of ``test_export_c.py`` runs the full sets).
Relative error as in ``test_export_c.py`` (max |C − numpy| over the set / max |numpy|): ≤ 1e-12 in
double, ≤ 1e-5 in float. The numpy reference is computed once per model for both scalar types.

UR5's double errors (≈ 2e-13 value, ≈ 8e-13 gradient and curvature) are its heads' conditioning,
not the generator's: their first layers carry a folded input normalisation (weights up to 660),
so one ulp of feature rounding moves Γ by ≈ 1e-13 relative — numpy's own value changes by 6e-14
when its relative pose is summed in another order.
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import json
import shutil
import subprocess
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.export.c.compiled import (
    CompiledPairwiseSCAModel,
    select_backend,
    to_compiled,
)
from boundary_learn.export.c.generator import CodegenError, form_key, generate, load_any
from boundary_learn.export.pairwise import PairwiseSCAModel
from boundary_learn_cli.main import app

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
TOL = {"double": 1e-12, "float": 1e-5}
N_VALUE, N_DIR, N_HESS = 10_000, 2_000, 200
PAIRWISE = ["panda_sca_pairwise", "ur5_sca_pairwise"]

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler on the PATH")


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("c_cache_pairwise")


def _rel(a: Any, b: Any) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    scale = float(np.abs(b).max())
    return float(np.abs(a - b).max()) / (scale if scale > 0 else 1.0)


def _f32(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


@functools.cache
def _reference(name: str) -> SimpleNamespace:
    """The numpy evaluator's numbers on the test configurations (float32-representable)."""
    m = load_any(MODELS / f"{name}.npz", check_limits="ignore")
    rng = np.random.default_rng(22)
    q = _f32(rng.uniform(m.q_low, m.q_high, (N_VALUE, m.n_joints)))
    dq = _f32(rng.normal(size=(N_VALUE, m.n_joints)))
    v, g = m.value_and_gradient(q)
    d = [m.evaluate_directional(q[i], dq[i]) for i in range(N_DIR)]
    return SimpleNamespace(
        model=m, q=q, dq=dq, value=v, gradient=g, hessian=m.evaluate(q[:N_HESS])[2],
        pairs=m.pair_distances(q[:N_HESS]), dir_value=np.array([x[0] for x in d]),
        dir_gradient=np.array([x[1] for x in d]), curvature=np.array([x[2] for x in d]))


def test_pairwise_has_a_generator() -> None:
    m = load_any(MODELS / "panda_sca_pairwise.npz")
    assert isinstance(m, PairwiseSCAModel) and form_key(m) == "sca_pairwise"
    # the composed-SDF pairwise variant still has none: a clear error, not a wrong model
    stub = SimpleNamespace(kind="sca", form="pairwise_sdf", path=None, n_joints=7)
    with pytest.raises(CodegenError, match="sca_pairwise_sdf"):
        generate(stub, prefix="x", model_sha256="0" * 64)


@pytest.mark.parametrize("float_type", ["double", "float"])
@pytest.mark.parametrize("name", PAIRWISE)
def test_pairwise_c_matches_numpy(name: str, float_type: str, cache: Path) -> None:
    ref = _reference(name)
    c = to_compiled(ref.model, float_type=float_type, cache_dir=cache)
    assert isinstance(c, CompiledPairwiseSCAModel) and c.backend == "c"
    q, dq = ref.q, ref.dq
    v1, g1, c1 = c.directional_batch(q[:N_DIR], dq[:N_DIR])
    _, gh, hh = c.evaluate(q[:N_HESS])
    err = {
        "value": _rel(c.value(q), ref.value),
        "gradient": _rel(c.gradient(q), ref.gradient),
        "hessian": _rel(hh, ref.hessian),
        "hessian_gradient": _rel(gh, ref.gradient[:N_HESS]),
        "directional_value": _rel(v1, ref.dir_value),
        "directional_gradient": _rel(g1, ref.dir_gradient),
        "curvature": _rel(c1, ref.curvature),
    }
    # per-pair head distances (P_pair_values), through the library directly
    lib, dt = c._lib, c._lib.dtype
    fn = lib.cdll.bl_model_pair_values
    fn.argtypes, fn.restype = [ctypes.c_void_p, ctypes.c_void_p], None
    pv = np.empty(ref.pairs.shape, dtype=dt)
    qc = np.ascontiguousarray(q[:N_HESS], dtype=dt)
    for i in range(N_HESS):
        fn(qc[i].ctypes.data, pv[i].ctypes.data)
    err["pair_values"] = _rel(pv, ref.pairs)
    bad = {k: e for k, e in err.items() if not e <= TOL[float_type]}
    assert not bad, f"{name} ({float_type}): {err}"
    # the single-q control-loop call (per-thread buffers) is the batched one, bit for bit
    v, g, cv = c.evaluate_directional(q[0], dq[0], checked=False)
    assert (v, cv) == (float(v1[0]), float(c1[0]))
    np.testing.assert_array_equal(g, g1[0])


def test_select_backend_c_runs_the_pairwise_model(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # the default cache, kept in the test
    m = load_any(MODELS / "panda_sca_pairwise.npz", check_limits="raise")
    c = select_backend(m, "c")
    assert isinstance(c, CompiledPairwiseSCAModel) and isinstance(c, PairwiseSCAModel)
    assert c.library_path.is_relative_to(tmp_path)
    assert (c.margin, c.tau, c.pair_links, c.check_limits) == (m.margin, m.tau, m.pair_links,
                                                               "raise")
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.uniform(m.lower, m.upper)
        dq = rng.normal(size=m.n_joints)
        v0, g0, k0 = m.evaluate_directional(q, dq)
        v1, g1, k1 = c.evaluate_directional(q, dq)
        assert abs(v1 - v0) <= 1e-12 * max(abs(v0), 0.1)
        np.testing.assert_allclose(g1, g0, rtol=0, atol=1e-12 * max(np.abs(g0).max(), 1.0))
        assert abs(k1 - k0) <= 1e-12 * max(abs(k0), 1.0)
        assert abs(c.value(q) - m.value(q)) <= 1e-13
        np.testing.assert_allclose(c.gradient(q), m.gradient(q), rtol=0, atol=1e-12)
    # the per-pair diagnostics stay the numpy evaluator's
    np.testing.assert_array_equal(c.pair_distances(q), m.pair_distances(q))


def test_controller_rows_identical_with_pairwise_c_backend(cache: Path) -> None:
    """The self-collision barrier rows (h, ∇h, curvature) from numpy and compiled pairwise."""
    from boundary_learn.control.constraints.self_collision import SelfCollisionBarrier
    from boundary_learn.control.state import RobotState

    m = load_any(MODELS / "panda_sca_pairwise.npz")
    rows = {}
    for backend, ev in (("numpy", m), ("c", to_compiled(m, cache_dir=cache))):
        bar = SelfCollisionBarrier(ev, eps=m.margin, squash=10.0)
        rng = np.random.default_rng(3)
        out = []
        for _ in range(20):
            st = RobotState.__new__(RobotState)
            object.__setattr__(st, "q", rng.uniform(m.lower, m.upper))
            object.__setattr__(st, "dq", rng.normal(size=7))
            object.__setattr__(st, "trusted", True)
            bv = bar.evaluate(st)
            out.append(np.concatenate([bv.h, bv.grad.ravel(), bv.curvature]))
        rows[backend] = np.concatenate(out)
    assert _rel(rows["c"], rows["numpy"]) <= 1e-12


def test_cli_export_c_pairwise_compiles_pedantic(tmp_path: Path) -> None:
    m = load_any(MODELS / "panda_sca_pairwise.npz")
    for ft in ("double", "float"):
        out = tmp_path / ft
        r = CliRunner().invoke(app, ["export", "c", str(MODELS / "panda_sca_pairwise.npz"),
                                     "--out", str(out), "--prefix", "pw", "--float", ft,
                                     "--json"], env={"COLUMNS": "150"})
        assert r.exit_code == 0, r.output
        d = json.loads(r.output)
        assert d["form"] == "sca_pairwise" and d["n_joints"] == 7 and d["float"] == ft
        assert sorted(p.name for p in out.iterdir()) == ["CMakeLists.txt", "pw.c", "pw.h",
                                                         "pw.pc.in"]
        h = (out / "pw.h").read_text()
        for s in ("#define pw_N_PAIRS 18", f"#define pw_SMOOTH_MIN_TAU {m.tau!r}",
                  '#define pw_FORM "pairwise"', "void pw_pair_values(const pw_real *q",
                  "extern const double pw_pair_margin[pw_N_PAIRS];",
                  "pw_real pw_directional(const pw_real *q, const pw_real *dq"):
            assert s in h, s
        for (a, b), e in zip(m.pair_links, m.pair_margin, strict=True):
            assert f"{a:<22} {b:<22} {float(e):.9g}" in h
        src = (out / "pw.c").read_text()
        assert "malloc" not in src and "static const pw_real pw_NET0_w0" in src
        # C99, no allocation, libm only: clean under -pedantic -Wall -Wextra, links with -lm
        assert CC is not None
        cmd = [CC, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wshadow", "-Werror", "-O1",
               "-fPIC", "-shared", str(out / "pw.c"), "-o", str(out / "libpw.so"), "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("hidden", [[128], [24, 40, 8], [200, 16]])
def test_other_head_shapes(hidden: list[int], cache: Path) -> None:
    """The head kernel is generated per width list: depth 1–3, widths not multiples of 16 and
    wider than a 64-block (random heads on the Panda's pairs, against numpy)."""
    from boundary_learn.export.tanh_core import MLPWeights

    m = load_any(MODELS / "panda_sca_pairwise.npz", check_limits="ignore")
    rng = np.random.default_rng(7)
    widths = [12, *hidden, 1]
    heads = [MLPWeights(tuple(rng.normal(size=(o, i)) / np.sqrt(i)
                              for i, o in itertools.pairwise(widths)),
                        tuple(0.1 * rng.normal(size=o) for o in widths[1:]))
             for _ in range(m.n_pairs)]
    mr = PairwiseSCAModel(m.meta, m.tree, heads, m.pair_margin, m.path)
    c = to_compiled(mr, cache_dir=cache)
    q = rng.uniform(m.q_low, m.q_high, (100, m.n_joints))
    dq = rng.normal(size=q.shape)
    h0 = mr.evaluate(q[:30])[2]
    d0 = [mr.evaluate_directional(a, b) for a, b in zip(q, dq, strict=True)]
    v1, g1, c1 = c.directional_batch(q, dq)
    assert _rel(c.value(q), mr.value(q)) <= 1e-12
    assert _rel(c.gradient(q), mr.gradient(q)) <= 1e-12
    assert _rel(c.evaluate(q[:30])[2], h0) <= 1e-12
    assert _rel(v1, [d[0] for d in d0]) <= 1e-12
    assert _rel(g1, np.array([d[1] for d in d0])) <= 1e-12
    assert _rel(c1, [d[2] for d in d0]) <= 1e-12

"""Generated C evaluators (``boundary-learn export c``, the compiled back-end) vs numpy.

The generated code is compiled with the system C compiler during the test run and compared with
the numpy evaluator on 10 000 random configurations (seeded). Relative error of a quantity =
max over configurations and components |C − numpy| / max |numpy| (its scale on the test set):
≤ 1e-12 in double, ≤ 1e-5 in float (inputs representable in float32, so both evaluate the same
q, q̇, x). Fast tests cover one model of every form; ``slow`` ones every shipped model.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.errors import CompilerError, JointLimitError, RobotMismatchError
from boundary_learn.export.c.build import find_compiler, write_export
from boundary_learn.export.c.compiled import (
    CompiledSCAModel,
    CompiledStructuredJSDF,
    select_backend,
    to_compiled,
)
from boundary_learn.export.c.generator import GENERATORS, form_key, generate, load_any
from boundary_learn.export.evaluators import SCAModel
from boundary_learn.export.modelfile import ModelFileError, read_model_file, write_model_file
from boundary_learn_cli.main import app

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
N = 10_000
TOL = {"double": 1e-12, "float": 1e-5}
FAST = ["panda_sca_paper_arch", "panda_sca_distance", "panda_sca_svm", "panda_jsdf_compact",
        "panda_jsdf_monolithic"]
SHIPPED_ALL = sorted(p.stem for p in MODELS.glob("*.npz"))
#: every shipped model has a C generator (the pairwise form's tests: test_export_c_pairwise.py)
SHIPPED = SHIPPED_ALL
#: the pairwise form's numpy Hessian is ≈ 9 ms per configuration: fewer in the slow test
N_HESS_SLOW = {"panda_sca_pairwise": 1000, "ur5_sca_pairwise": 1000}

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler on the PATH")


@pytest.fixture(scope="session")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("c_cache")


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    scale = float(np.abs(b).max())
    return float(np.abs(a - b).max()) / (scale if scale > 0 else 1.0)


def _f32(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def _compare(name: str, float_type: str, cache: Path, n: int = N,
             n_hess: int = N) -> dict[str, float]:
    """Max relative errors of the C evaluator vs numpy (value, gradient, Hessian, directional)."""
    m = load_any(MODELS / f"{name}.npz", check_limits="ignore")
    c = to_compiled(m, float_type=float_type, cache_dir=cache)
    rng = np.random.default_rng(22)
    q = _f32(rng.uniform(m.q_low, m.q_high, (n, m.n_joints)))
    dq = _f32(rng.normal(size=(n, m.n_joints)))
    err: dict[str, float] = {}
    if m.kind in ("sca", "sca_svm"):
        v0, g0 = m.value(q), m.gradient(q)
        err["value"] = _rel(c.value(q), v0)
        err["gradient"] = _rel(c.gradient(q), g0)
        h0 = m.evaluate(q[:n_hess])[2]
        err["hessian"] = _rel(c.evaluate(q[:n_hess])[2], h0)
        d0 = [m.evaluate_directional(qi, di) for qi, di in zip(q, dq, strict=True)]
        v1, g1, c1 = c.directional_batch(q, dq)
        err["directional_value"] = _rel(v1, np.array([d[0] for d in d0]))
        err["directional_gradient"] = _rel(g1, np.array([d[1] for d in d0]))
        err["curvature"] = _rel(c1, np.array([d[2] for d in d0]))
        # the single-q control-loop path (per-thread buffers) agrees with the batched one
        v, g, cv = c.evaluate_directional(q[0], dq[0], checked=False)
        assert (v, cv) == (float(v1[0]), float(c1[0]))
        np.testing.assert_array_equal(g, g1[0])
    else:
        x = _f32(rng.uniform(-0.6, 0.6, (n, 3)) + np.array([0.3, 0.0, 0.45]))
        err["value"] = _rel(c.value(q, x), m.value(q, x))
        err["gradient"] = _rel(c.gradient(q, x), m.gradient(q, x))
        err["hessian"] = _rel(c.evaluate(q[:n_hess], x[:n_hess])[2],
                              m.evaluate(q[:n_hess], x[:n_hess])[2])
        k = 3  # K points per configuration, as the controller's obstacle rows
        sel = range(0, n, k)
        d0 = [m.evaluate_directional(q[i], dq[i], x[i : i + k]) for i in sel]
        d1 = [c.evaluate_directional(q[i], dq[i], x[i : i + k]) for i in sel]
        for j, key in enumerate(("directional_value", "directional_gradient", "curvature")):
            err[key] = _rel(np.concatenate([d[j] for d in d1]),
                            np.concatenate([d[j] for d in d0]))
    return err


@pytest.mark.parametrize("float_type", ["double", "float"])
@pytest.mark.parametrize("name", FAST)
def test_generated_c_matches_numpy(name: str, float_type: str, cache: Path) -> None:
    # fast: the control model on the full 10 000 configurations, the others on fewer (the
    # numpy reference is the slow side); every model on 10 000 in the slow test below
    full = name == "panda_sca_paper_arch"
    err = _compare(name, float_type, cache, n=N if full else 600, n_hess=N if full else 200)
    bad = {k: v for k, v in err.items() if not v <= TOL[float_type]}
    assert not bad, f"{name} ({float_type}): {err}"


@pytest.mark.slow
@pytest.mark.parametrize("float_type", ["double", "float"])
@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_model_matches_numpy(name: str, float_type: str, cache: Path) -> None:
    err = _compare(name, float_type, cache, n_hess=N_HESS_SLOW.get(name, N))
    bad = {k: v for k, v in err.items() if not v <= TOL[float_type]}
    assert not bad, f"{name} ({float_type}): {err}"


def test_pairwise_form_is_exported(tmp_path: Path) -> None:
    r = _cli("export", "c", str(MODELS / "panda_sca_pairwise.npz"), "--out", str(tmp_path / "c"),
             "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["form"] == "sca_pairwise"


def test_every_shipped_form_has_a_generator() -> None:
    forms = {form_key(load_any(MODELS / f"{s}.npz")) for s in SHIPPED}
    assert forms == set(GENERATORS) == {"sca_mlp", "sca_svm", "sca_pairwise",
                                        "jsdf_structured", "jsdf_monolithic"}


def test_header_records_identity() -> None:
    p = MODELS / "ur5_sca.npz"
    m = load_any(p)
    g = generate(m, prefix="ur5")
    sha = hashlib.sha256(p.read_bytes()).hexdigest()
    for text in (g.header, g.source):
        assert f"model sha256      {sha}" in text
    for s in (f'#define ur5_MODEL_SHA256 "{sha}"', f'#define ur5_ROBOT_NAME "{m.robot_name}"',
              f'#define ur5_URDF_SHA256 "{m.urdf_sha256}"',
              f'#define ur5_PAIR_SET_SHA256 "{m.pair_set_sha256}"', "#define ur5_N_JOINTS 6",
              f"#define ur5_MARGIN {m.margin!r}", '#define ur5_GENERATOR_VERSION "2"',
              "#define ur5_UNITS_INPUT", "int ur5_in_range(const ur5_real *q);"):
        assert s in g.header, s
    assert all(n in g.header for n in m.joint_names)
    assert "const double ur5_q_low[6] = {" in g.source


def test_flipped_weight_byte_changes_recorded_hash(tmp_path: Path) -> None:
    src = MODELS / "panda_sca_paper_arch.npz"
    meta, arrays = read_model_file(src)
    w = arrays["W1"].copy()
    raw = w.view(np.uint8)
    raw[17] ^= 0x01  # one flipped bit of one weight
    arrays["W1"] = w
    for k in ("array_sha256", "meta_sha256", "format", "format_version"):
        meta.pop(k, None)
    edited = write_model_file(tmp_path / "edited.npz", arrays, meta)
    g0, g1 = generate(src, prefix="m"), generate(edited, prefix="m")
    assert g0.model_sha256 != g1.model_sha256
    assert g1.model_sha256 == hashlib.sha256(edited.read_bytes()).hexdigest()
    assert g1.model_sha256 in g1.header and g0.model_sha256 not in g1.header
    # a byte flipped in the file itself: refused as corrupt, nothing generated
    blob = bytearray(src.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(bytes(blob))
    with pytest.raises(ModelFileError):
        generate(bad)


def _cli(*args: str):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "150"})


def test_cli_export_c(tmp_path: Path) -> None:
    out = tmp_path / "exp"
    r = _cli("export", "c", str(MODELS / "panda_jsdf_compact.npz"), "--out", str(out),
             "--prefix", "jsdf", "--float", "float", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["form"] == "jsdf_structured" and d["float"] == "float" and d["n_links"] == 9
    assert sorted(p.name for p in out.iterdir()) == ["CMakeLists.txt", "jsdf.c", "jsdf.h",
                                                     "jsdf.pc.in"]
    assert "typedef float jsdf_real;" in (out / "jsdf.h").read_text()
    before = (out / "jsdf.c").read_text()
    r = _cli("export", "c", str(MODELS / "panda_jsdf_compact.npz"), "--out", str(out),
             "--prefix", "jsdf")
    assert r.exit_code == 2 and "--force" in r.output and r.output.count("\n") == 1
    assert (out / "jsdf.c").read_text() == before  # nothing overwritten
    r = _cli("export", "c", str(MODELS / "panda_jsdf_compact.npz"), "--out", str(out),
             "--prefix", "jsdf", "--force")
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize(("args", "needle"), [
    (["models/ur5_sca.npz", "--robot", "panda"], "trained for robot 'ur5'"),
    (["models/nothere.npz"], "not found"),
    (["models/panda_sca.npz", "--float", "half"], "--float must be one of"),
    (["models/panda_sca.npz", "--prefix", "9bad"], "not a C identifier"),
])
def test_cli_export_c_errors(tmp_path: Path, args: list[str], needle: str,
                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    r = _cli("export", "c", *args, "--out", str(tmp_path / "o"))
    assert r.exit_code == 2, r.output
    assert needle in r.output and r.output.startswith("error:") and "Traceback" not in r.output


def test_compiled_backend_protocol(cache: Path) -> None:
    m = load_any(MODELS / "panda_sca_paper_arch.npz", check_limits="raise")
    c = to_compiled(m, cache_dir=cache)
    assert isinstance(c, CompiledSCAModel) and isinstance(c, SCAModel) and c.backend == "c"
    assert (c.margin, c.meta, c.joint_names, c.check_limits) == (m.margin, m.meta,
                                                                 m.joint_names, "raise")
    assert to_compiled(c) is c and select_backend(m, "numpy") is m
    q = (m.lower + m.upper) / 2
    bad = q.copy()
    bad[0] = m.upper[0] + 0.5
    with pytest.raises(JointLimitError):
        c.evaluate_directional(bad, np.zeros(7))
    with pytest.raises(JointLimitError):
        c.value(bad)
    c.evaluate_directional(bad, np.zeros(7), checked=False)  # the unchecked fast path
    ur5 = load_any(MODELS / "ur5_sca.npz")
    with pytest.raises(RobotMismatchError):
        c.check_robot(None, joint_names=ur5.joint_names)
    # cached: the second build is the same library, not recompiled
    lib = c.library_path
    mtime = lib.stat().st_mtime_ns
    assert to_compiled(m, cache_dir=cache).library_path == lib
    assert lib.stat().st_mtime_ns == mtime
    j = to_compiled(load_any(MODELS / "panda_jsdf_compact.npz"), cache_dir=cache)
    assert isinstance(j, CompiledStructuredJSDF) and j.link_names == load_any(
        MODELS / "panda_jsdf_compact.npz").link_names


def test_no_compiler_is_one_line_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from boundary_learn_cli._common import classify

    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(CompilerError) as e:
        find_compiler()
    code, msg = classify(e.value)
    assert code == 2 and "\n" not in msg and "no C compiler" in msg and "numpy" in msg
    m = load_any(MODELS / "panda_sca_paper_arch.npz")
    with pytest.raises(CompilerError):
        to_compiled(m, cache_dir=tmp_path)


def test_write_export_refuses_existing(tmp_path: Path) -> None:
    from boundary_learn.errors import OutputExistsError

    g = generate(MODELS / "panda_sca_paper_arch.npz", prefix="p")
    write_export(g, tmp_path)
    with pytest.raises(OutputExistsError):
        write_export(g, tmp_path)


def test_controller_rows_identical_with_c_backend(cache: Path) -> None:
    """The C2/C3 barrier rows of the controller from numpy and compiled evaluators."""
    from boundary_learn.control.constraints.external_collision import ExternalCollisionBarrier
    from boundary_learn.control.constraints.self_collision import SelfCollisionBarrier
    from boundary_learn.control.state import RobotState

    sca = load_any(MODELS / "panda_sca_paper_arch.npz")
    jsdf = load_any(MODELS / "panda_jsdf_compact.npz")
    obst = [(np.array([0.45, -0.15, 0.45]), 0.05), (np.array([0.3, 0.3, 0.6]), 0.1)]
    rows = {}
    for backend in ("numpy", "c"):
        s_ev = select_backend(sca, backend) if backend == "numpy" else to_compiled(
            sca, cache_dir=cache)
        j_ev = select_backend(jsdf, backend) if backend == "numpy" else to_compiled(
            jsdf, cache_dir=cache)
        bars = (SelfCollisionBarrier(s_ev, eps=sca.margin, squash=10.0),
                ExternalCollisionBarrier(j_ev, obst))
        rng = np.random.default_rng(3)
        out = []
        for _ in range(20):
            q = rng.uniform(sca.lower, sca.upper)
            dq = rng.normal(size=7)
            st = RobotState.__new__(RobotState)
            object.__setattr__(st, "q", q)
            object.__setattr__(st, "dq", dq)
            object.__setattr__(st, "trusted", True)
            for b in bars:
                bv = b.evaluate(st)
                out.append(np.concatenate([bv.h, bv.grad.ravel(), bv.curvature]))
        rows[backend] = np.concatenate(out)
    assert _rel(rows["c"], rows["numpy"]) <= 1e-12


def test_committed_example_code_is_current() -> None:
    ex = ROOT / "examples" / "cpp_cbf_row" / "generated"
    g = generate(MODELS / "panda_sca_paper_arch.npz", prefix="panda_sca_paper_arch")
    assert (ex / "panda_sca_paper_arch.h").read_text() == g.header, (
        "regenerate: boundary-learn export c models/panda_sca_paper_arch.npz --out "
        "examples/cpp_cbf_row/generated --force")
    assert (ex / "panda_sca_paper_arch.c").read_text() == g.source


@pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("c++") is None,
                    reason="cmake / a C++ compiler not installed")
def test_cpp_example_cbf_row_matches_python(tmp_path: Path) -> None:
    """examples/cpp_cbf_row built with CMake; its CBF row equals the controller's (numpy)."""
    from boundary_learn.control.constraints.self_collision import SelfCollisionBarrier
    from boundary_learn.control.state import RobotState

    build = tmp_path / "build"
    for cmd in (["cmake", "-S", str(ROOT / "examples" / "cpp_cbf_row"), "-B", str(build)],
                ["cmake", "--build", str(build)]):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
    sca = load_any(MODELS / "panda_sca_paper_arch.npz")
    bar = SelfCollisionBarrier(sca, eps=sca.margin, k1=100.0, k2=20.0, squash=10.0)
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = rng.uniform(sca.lower, sca.upper)
        dq = rng.normal(size=7)
        args = [repr(float(v)) for v in (*q, *dq)]
        r = subprocess.run([str(build / "cbf_row"), *args], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, r.stderr
        got = json.loads(r.stdout)
        st = RobotState.__new__(RobotState)
        object.__setattr__(st, "q", q)
        object.__setattr__(st, "dq", dq)
        object.__setattr__(st, "trusted", True)
        bv = bar.evaluate(st)
        hdot = float(bv.grad[0] @ dq)
        beta = -100.0 * bv.h[0] - 20.0 * hdot - bv.curvature[0]
        assert got["model_sha256"] == hashlib.sha256(
            (MODELS / "panda_sca_paper_arch.npz").read_bytes()).hexdigest()
        np.testing.assert_allclose(got["h"], bv.h[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got["grad"], bv.grad[0], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(got["curvature"], bv.curvature[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(got["beta"], beta, rtol=1e-12, atol=1e-9)
    # stdin works too, and a wrong count is a one-line error (exit 2)
    r = subprocess.run([str(build / "cbf_row")], input="0 1 2", capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("error:")

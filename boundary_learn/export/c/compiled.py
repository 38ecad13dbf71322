"""The compiled back-end of the evaluator protocol: ctypes over the generated C code.

:func:`load_compiled` (a model file) and :func:`to_compiled` (an already loaded numpy evaluator)
return an evaluator whose numbers come from the generated C (:mod:`.generator`), built on demand
with the system compiler and cached by the model file's hash (:func:`.build.build_shared`). The
object *is* the numpy evaluator's class (a subclass: :class:`CompiledSCAModel` of
:class:`~boundary_learn.export.evaluators.SCAModel`, :class:`CompiledPairwiseSCAModel`,
:class:`CompiledSVMBoundary`,
:class:`CompiledStructuredJSDF`, :class:`CompiledMonolithicJSDF`) with the same state, so its
metadata, ``margin``, ``check_robot``, ``check_limits`` (and every method the C code does not
provide, e.g. the JSDF's ``gradient_x``) are the numpy evaluator's; ``value``, ``gradient``,
``hessian``, ``evaluate`` and ``evaluate_directional`` call C. ``backend`` is ``"c"`` (numpy
evaluators have none; :func:`evaluator_backend` reads it).

numpy stays the default everywhere; :func:`select_backend` (``"numpy"`` | ``"c"``) is what the
controller factories, the simulation and the benchmarks use. Without a compiler it raises
:class:`~boundary_learn.errors.CompilerError` with one line.

The control-loop call (``evaluate_directional(q, dq, checked=False)``) copies q, q̇ into
per-thread buffers and calls one C function (about 1–2 µs of Python/ctypes overhead); the
results are fresh arrays, as with numpy.
"""

from __future__ import annotations

import ctypes
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from boundary_learn.errors import ConfigError
from boundary_learn.export.c.build import build_shared
from boundary_learn.export.c.generator import FLOAT_TYPES, generate, load_any
from boundary_learn.export.evaluators import SCAModel
from boundary_learn.export.jsdf import MonolithicJSDF, StructuredJSDF
from boundary_learn.export.pairwise import PairwiseSCAModel
from boundary_learn.export.svm import SVMBoundary

__all__ = [
    "EVALUATOR_BACKENDS",
    "CompiledMonolithicJSDF",
    "CompiledPairwiseSCAModel",
    "CompiledSCAModel",
    "CompiledSVMBoundary",
    "CompiledStructuredJSDF",
    "evaluator_backend",
    "load_compiled",
    "select_backend",
    "to_compiled",
]

#: the evaluator back-ends ``--evaluator`` takes
EVALUATOR_BACKENDS = ("numpy", "c")

_P = ctypes.c_void_p
_N = ctypes.c_size_t


class _Lib:
    """The shared library's functions with their ctypes signatures."""

    def __init__(self, path: Path, prefix: str, float_type: str, sca: bool) -> None:
        self.path = path
        self.cdll = ctypes.CDLL(str(path))
        self.dtype = np.float64 if float_type == "double" else np.float32
        real = ctypes.c_double if float_type == "double" else ctypes.c_float

        def fn(name: str, args: list[Any], res: Any = None) -> Any:
            f = getattr(self.cdll, f"{prefix}_{name}")
            f.argtypes = args
            f.restype = res
            return f

        if sca:
            self.directional = fn("directional", [_P, _P, _P, _P], real)
            self.value_batch = fn("value_batch", [_N, _P, _P])
            self.value_gradient_batch = fn("value_gradient_batch", [_N, _P, _P, _P])
            self.hessian_batch = fn("value_gradient_hessian_batch", [_N, _P, _P, _P, _P])
            self.directional_batch = fn("directional_batch", [_N, _P, _P, _P, _P, _P])
        else:
            self.directional = fn("directional", [_P, _P, _N, _P, _P, _P, _P])
            self.value_batch = fn("value_batch", [_N, _P, _P, _P])
            self.value_gradient_batch = fn("value_gradient_batch", [_N, _P, _P, _P, _P])
            self.hessian_batch = fn("value_gradient_hessian_batch", [_N, _P, _P, _P, _P, _P])
            self.directional_batch = fn("directional_batch", [_N, _P, _P, _P, _P, _P, _P])


def _ptr(a: np.ndarray) -> int:
    return int(a.ctypes.data)


class _Compiled:
    """Shared state of the compiled evaluators (set by :func:`to_compiled`)."""

    backend = "c"
    _lib: _Lib
    _tls: threading.local

    @property
    def library_path(self) -> Path:
        """The shared library in the cache."""
        return self._lib.path

    def _in(self, a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=self._lib.dtype)


class _CompiledSCA(_Compiled):
    """SCA protocol over the C functions (q (n,) or (B, n))."""

    n_joints: int
    _q: Any
    _q_dq: Any

    def value(self, q: np.ndarray) -> Any:
        qb, single = self._q(q)
        qc = self._in(qb)
        out = np.empty(len(qc), dtype=self._lib.dtype)
        self._lib.value_batch(len(qc), _ptr(qc), _ptr(out))
        v = out.astype(np.float64, copy=False)
        return float(v[0]) if single else v

    def value_and_gradient(self, q: np.ndarray) -> tuple[Any, np.ndarray]:
        qb, single = self._q(q)
        qc = self._in(qb)
        v = np.empty(len(qc), dtype=self._lib.dtype)
        g = np.empty(qc.shape, dtype=self._lib.dtype)
        self._lib.value_gradient_batch(len(qc), _ptr(qc), _ptr(v), _ptr(g))
        v64, g64 = v.astype(np.float64, copy=False), g.astype(np.float64, copy=False)
        return (float(v64[0]), g64[0]) if single else (v64, g64)

    def gradient(self, q: np.ndarray) -> np.ndarray:
        return self.value_and_gradient(q)[1]

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """(Γ, ∇Γ, ∇²Γ): (B,), (B, n), (B, n, n) — or unbatched for q (n,)."""
        qb, single = self._q(q)
        qc = self._in(qb)
        b, n = qc.shape
        v = np.empty(b, dtype=self._lib.dtype)
        g = np.empty((b, n), dtype=self._lib.dtype)
        h = np.empty((b, n, n), dtype=self._lib.dtype)
        self._lib.hessian_batch(b, _ptr(qc), _ptr(v), _ptr(g), _ptr(h))
        v64, g64, h64 = (a.astype(np.float64, copy=False) for a in (v, g, h))
        return (float(v64[0]), g64[0], h64[0]) if single else (v64, g64, h64)

    def hessian(self, q: np.ndarray) -> np.ndarray:
        return self.evaluate(q)[2]

    def _buffers(self) -> SimpleNamespace:
        b = getattr(self._tls, "b", None)
        if b is None:
            n, dt = self.n_joints, self._lib.dtype
            b = SimpleNamespace(q=np.empty(n, dt), dq=np.empty(n, dt), g=np.empty(n, dt),
                                c=np.empty(1, dt))
            b.args = (_ptr(b.q), _ptr(b.dq), _ptr(b.g), _ptr(b.c))
            self._tls.b = b
        return b

    def evaluate_directional(self, q: np.ndarray, dq: np.ndarray, *,
                             checked: bool = True) -> tuple[float, np.ndarray, float]:
        """(Γ, ∇Γ (n,), q̇ᵀ∇²Γ q̇) from the generated C (second-order forward mode); as the numpy
        evaluator's, ``checked=False`` skips the shape/finiteness/joint-range checks."""
        if checked:
            q, dq = self._q_dq(q, dq)
        b = self._buffers()
        b.q[:] = q
        b.dq[:] = dq
        v = self._lib.directional(*b.args)
        return float(v), b.g.astype(np.float64), float(b.c[0])

    def directional_batch(self, q: np.ndarray, dq: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched (Γ (B,), ∇Γ (B, n), q̇ᵀ∇²Γ q̇ (B,)) for q, dq (B, n) (checked like ``value``)."""
        qb, _ = self._q(q)
        qc, dc = self._in(qb), self._in(np.asarray(dq, dtype=np.float64).reshape(qb.shape))
        bsz, n = qc.shape
        v = np.empty(bsz, self._lib.dtype)
        g = np.empty((bsz, n), self._lib.dtype)
        c = np.empty(bsz, self._lib.dtype)
        self._lib.directional_batch(bsz, _ptr(qc), _ptr(dc), _ptr(v), _ptr(g), _ptr(c))
        return tuple(a.astype(np.float64, copy=False) for a in (v, g, c))  # type: ignore[return-value]


class _CompiledJSDF(_Compiled):
    """JSDF protocol over the C functions: q (n,) / (B, n) with x (3,) / (B, 3)."""

    n_joints: int
    n_links: int
    _qx: Any
    _qdx: Any

    def _pairs(self, q: np.ndarray, x: np.ndarray, order: int) -> tuple[Any, ...]:
        qb, xb, single = self._qx(q, x)
        qc, xc = self._in(qb), self._in(xb)
        bsz, n, nl, dt = qc.shape[0], self.n_joints, self.n_links, self._lib.dtype
        v = np.empty((bsz, nl), dt)
        g = np.empty((bsz, nl, n), dt) if order >= 1 else None
        h = np.empty((bsz, nl, n, n), dt) if order >= 2 else None
        if order == 0:
            self._lib.value_batch(bsz, _ptr(qc), _ptr(xc), _ptr(v))
        elif order == 1:
            assert g is not None
            self._lib.value_gradient_batch(bsz, _ptr(qc), _ptr(xc), _ptr(v), _ptr(g))
        else:
            assert g is not None and h is not None
            self._lib.hessian_batch(bsz, _ptr(qc), _ptr(xc), _ptr(v), _ptr(g), _ptr(h))
        out = [a.astype(np.float64, copy=False) if a is not None else None for a in (v, g, h)]
        if single:
            out = [a[0] if a is not None else None for a in out]
        return tuple(out)

    def value(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L) signed distances (m) — (L,) for a single q and x."""
        return self._pairs(q, x, 0)[0]

    def gradient(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L, n) ∂Γ/∂q."""
        return self._pairs(q, x, 1)[1]

    def evaluate(self, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Γ, ∂Γ/∂q, ∂²Γ/∂q²): (B, L), (B, L, n), (B, L, n, n)."""
        v, g, h = self._pairs(q, x, 2)
        return v, g, h

    def hessian(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        return self._pairs(q, x, 2)[2]

    def _buffers(self, k: int) -> SimpleNamespace:
        d = getattr(self._tls, "d", None)
        if d is None:
            d = self._tls.d = {}
        b = d.get(k)
        if b is None:
            n, nl, dt = self.n_joints, self.n_links, self._lib.dtype
            b = SimpleNamespace(q=np.empty(n, dt), dq=np.empty(n, dt), x=np.empty((k, 3), dt),
                                v=np.empty((k, nl), dt), g=np.empty((k, nl, n), dt),
                                c=np.empty((k, nl), dt))
            b.args = (_ptr(b.q), _ptr(b.dq), k, _ptr(b.x), _ptr(b.v), _ptr(b.g), _ptr(b.c))
            d[k] = b
        return b

    def evaluate_directional(self, q: np.ndarray, dq: np.ndarray, x: np.ndarray, *,
                             checked: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Γ, ∂Γ/∂q, q̇ᵀ∂²Γ/∂q²q̇) from the generated C; shapes and ``checked`` as the numpy
        evaluator's (x (3,) → (L,), (L, n), (L,); x (K, 3) → (K, …))."""
        single = False
        if checked:
            q, dq, x, single = self._qdx(q, dq, x)
            if x.shape[0] == 0:
                n_l, n = self.n_links, self.n_joints
                return np.zeros((0, n_l)), np.zeros((0, n_l, n)), np.zeros((0, n_l))
        b = self._buffers(x.shape[0])
        b.q[:] = q
        b.dq[:] = dq
        b.x[:] = x
        self._lib.directional(*b.args)
        v, g, c = (a.astype(np.float64) for a in (b.v, b.g, b.c))
        return (v[0], g[0], c[0]) if single else (v, g, c)


class CompiledSCAModel(_CompiledSCA, SCAModel):
    """:class:`~boundary_learn.export.evaluators.SCAModel` evaluated by generated C."""


class CompiledPairwiseSCAModel(_CompiledSCA, PairwiseSCAModel):
    """:class:`~boundary_learn.export.pairwise.PairwiseSCAModel` evaluated by generated C (Γ and
    its derivatives; the per-pair methods, e.g. ``pair_distances``, stay numpy)."""


class CompiledSVMBoundary(_CompiledSCA, SVMBoundary):
    """:class:`~boundary_learn.export.svm.SVMBoundary` evaluated by generated C."""


class CompiledStructuredJSDF(_CompiledJSDF, StructuredJSDF):
    """:class:`~boundary_learn.export.jsdf.StructuredJSDF` evaluated by generated C."""


class CompiledMonolithicJSDF(_CompiledJSDF, MonolithicJSDF):
    """:class:`~boundary_learn.export.jsdf.MonolithicJSDF` evaluated by generated C."""


_CLASSES: dict[type, type] = {
    SCAModel: CompiledSCAModel,
    PairwiseSCAModel: CompiledPairwiseSCAModel,
    SVMBoundary: CompiledSVMBoundary,
    StructuredJSDF: CompiledStructuredJSDF,
    MonolithicJSDF: CompiledMonolithicJSDF,
}


def to_compiled(model: Any, *, float_type: str = "double", cache_dir: str | Path | None = None,
                cflags: list[str] | None = None) -> Any:
    """The compiled twin of a loaded numpy evaluator (same state; C for the numbers).

    An already compiled evaluator is returned as is. Raises
    :class:`~boundary_learn.errors.CompilerError` without a compiler and
    :class:`~boundary_learn.errors.ConfigError` for an evaluator that is no exported model
    (e.g. an analytic stand-in)."""
    if getattr(model, "backend", None) == "c":
        return model
    if float_type not in FLOAT_TYPES:
        raise ConfigError(f"float_type must be one of {FLOAT_TYPES}, got {float_type!r}")
    cls = _CLASSES.get(type(model))
    if cls is None:
        raise ConfigError(f"no compiled back-end for {type(model).__name__} (only exported model "
                          "files: SCA (MLP, pairwise), SVM SCA, structured / monolithic JSDF)")
    gen = generate(model, float_type=float_type, prefix="bl_model")
    path = build_shared(gen, cache_dir=cache_dir, cflags=cflags)
    obj: Any = object.__new__(cls)
    obj.__dict__.update(model.__dict__)
    obj._lib = _Lib(path, gen.prefix, float_type, sca=gen.kind in ("sca", "sca_svm"))
    obj._tls = threading.local()
    return obj


def load_compiled(path: str | Path, *, robot: Any = None, joint_names: list[str] | None = None,
                  check_limits: str = "warn", float_type: str = "double",
                  cache_dir: str | Path | None = None) -> Any:
    """Load a model file (verified, as :func:`~boundary_learn.export.load_model`; SVM files
    too) and return its compiled evaluator (:func:`to_compiled`)."""
    m = load_any(path, check_limits=check_limits)
    m.check_robot(robot, joint_names) if m.kind != "sca_svm" else m.check_robot(robot)
    if m.kind == "sca_svm" and joint_names is not None:
        m.check_robot(None, joint_names)
    return to_compiled(m, float_type=float_type, cache_dir=cache_dir)


def evaluator_backend(model: Any) -> str:
    """``"c"`` for a compiled evaluator, else ``"numpy"``."""
    return str(getattr(model, "backend", "numpy"))


def select_backend(model: Any, backend: str) -> Any:
    """``model`` on the ``backend`` (``"numpy"``: unchanged; ``"c"``: :func:`to_compiled`;
    None passes through)."""
    if backend not in EVALUATOR_BACKENDS:
        raise ConfigError(f"--evaluator must be one of {', '.join(EVALUATOR_BACKENDS)}, got "
                          f"{backend!r}")
    if model is None or backend == "numpy":
        return model
    return to_compiled(model)

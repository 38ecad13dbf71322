"""What every C generator shares: the identity block, literals and arrays, the network
blocks and kernels, the entry points of the SCA and JSDF interfaces (the per-form generators:
:mod:`.generator`, :mod:`.pairwise`)."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn._version import __version__
from boundary_learn.errors import BoundaryLearnError, ConfigError
from boundary_learn.export.c.core import CORE
from boundary_learn.export.c.mlpkernel import blocked, kernel_name, mlp_kernel
from boundary_learn.export.tanh_core import MLPWeights

#: Bumped whenever the generated code changes (part of the compiled back-end's cache key).
GENERATOR_VERSION = "2"
FLOAT_TYPES = ("double", "float")


class CodegenError(BoundaryLearnError):
    """A model cannot be turned into C (unsupported form, bad prefix, ...)."""


@dataclass(frozen=True)
class GeneratedCode:
    """The generated files' text and what they describe.

    Attributes:
        prefix: C identifier prefix of every symbol (``P_value`` …).
        header, source: ``P.h`` and ``P.c``.
        kind, form: the model's kind (``sca``, ``sca_svm``, ``jsdf``) and generator form key.
        float_type: ``double`` or ``float``.
        model_sha256: SHA-256 of the model file's bytes.
        n_joints, n_links: sizes (n_links 0 for SCA models).
        stack_bytes: upper bound of the stack one call uses (scratch arrays).
    """

    prefix: str
    header: str
    source: str
    kind: str
    form: str
    float_type: str
    model_sha256: str
    n_joints: int
    n_links: int
    stack_bytes: int


# --------------------------------------------------------------------------- text helpers


def sanitize_prefix(name: str) -> str:
    """A valid C identifier prefix from ``name`` (e.g. a file stem): non-alphanumerics → ``_``."""
    p = re.sub(r"[^0-9A-Za-z_]", "_", name)
    if not p or p[0].isdigit():
        p = "m_" + p
    return p


def _check_prefix(prefix: str) -> str:
    if not re.fullmatch(r"[A-Za-z_][0-9A-Za-z_]{0,63}", prefix):
        raise ConfigError(f"--prefix {prefix!r} is not a C identifier (letters, digits, _; "
                          "not starting with a digit; at most 64 characters)")
    return prefix


def _lit(x: float, single: bool) -> str:
    """Exact C literal of a float64 (shortest round-trip) or of its float32 rounding."""
    if not math.isfinite(x):
        raise CodegenError(f"model holds a non-finite number ({x}); cannot generate C")
    if single:
        s = f"{float(np.float32(x)):.9g}"
        if "e" not in s and "." not in s:
            s += ".0"
        return s + "f"
    s = repr(float(x))
    if "e" not in s and "." not in s:
        s += ".0"
    return s


def _dlit(x: float) -> str:
    return _lit(x, False)


def _array(ctype: str, name: str, values: Any, single: bool = False, per_line: int = 6,
           fmt: Callable[[Any], str] | None = None) -> str:
    vals = np.asarray(values).ravel()
    f = fmt or (lambda v: _lit(float(v), single))
    items = [f(v) for v in vals] or ["0"]
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    body = ",\n    ".join(lines)
    return f"static const {ctype} {name}[{max(len(vals), 1)}] = {{\n    {body}\n}};\n"


def _int_array(name: str, values: Any, per_line: int = 16) -> str:
    return _array("int", name, np.asarray(values, dtype=np.int64), per_line=per_line,
                  fmt=lambda v: str(int(v)))


def _cstr(s: str) -> str:
    """C string literal, ASCII only (other bytes as octal escapes)."""
    out = []
    for b in s.encode():
        c = chr(b)
        if c in '"\\':
            out.append("\\" + c)
        elif 32 <= b < 127:
            out.append(c)
        else:
            out.append(f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def _comment(s: str) -> str:
    return s.replace("*/", "* /")


@dataclass
class _Ctx:
    prefix: str
    single: bool

    @property
    def t(self) -> str:
        return f"{self.prefix}_real"

    @property
    def a(self) -> str:
        return f"{self.prefix}_acc"


def _net_block(ctx: _Ctx, tag: str, net: MLPWeights) -> str:
    """Weights of one network as static const arrays and its ``P_net`` descriptor ``tag``."""
    p, t = ctx.prefix, ctx.t
    out = []
    for k, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        out.append(_array(f"{t}", f"{tag}_w{k}", np.ascontiguousarray(w.T), ctx.single))  # Wᵀ
        out.append(_array(f"{t}", f"{tag}_b{k}", b, ctx.single))
    nl = len(net.weights)
    out.append(_int_array(f"{tag}_dims", net.widths))
    out.append(f"static const {t} *const {tag}_w[{nl}] = {{"
               + ", ".join(f"{tag}_w{k}" for k in range(nl)) + "};\n")
    out.append(f"static const {t} *const {tag}_b[{nl}] = {{"
               + ", ".join(f"{tag}_b{k}" for k in range(nl)) + "};\n")
    out.append(f"static const {p}_net {tag} = {{{nl}, {tag}_dims, {tag}_w, {tag}_b}};\n")
    return "\n".join(out)


def _kernel_net_block(ctx: _Ctx, tag: str, net: MLPWeights) -> str:
    """The descriptor ``tagK`` the fixed-width kernels read (:mod:`.mlpkernel`): the weights in
    their blocked layout (:func:`~.mlpkernel.blocked`; a layer whose layout is unchanged shares
    ``tag``'s array). Requires :func:`_net_block` of ``tag`` before it."""
    p, t = ctx.prefix, ctx.t
    out, names = [], []
    for k, w in enumerate(net.weights):
        wt = np.ascontiguousarray(w.T)
        wb = blocked(wt)
        if np.array_equal(wb, wt.ravel()):
            names.append(f"{tag}_w{k}")
        else:
            out.append(_array(t, f"{tag}K_w{k}", wb, ctx.single))
            names.append(f"{tag}K_w{k}")
    nl = len(net.weights)
    out.append(f"static const {t} *const {tag}K_w[{nl}] = {{" + ", ".join(names) + "};\n")
    out.append(f"static const {p}_net {tag}K = {{{nl}, {tag}_dims, {tag}K_w, {tag}_b}};\n")
    return "\n".join(out)


def _kernel_text(ctx: _Ctx, widths: Any) -> tuple[str, str]:
    """(C text, function name) of the fixed-width kernel of networks of ``widths``."""
    p = ctx.prefix
    text = mlp_kernel(list(widths)).replace("@W@", f"{p}_real").replace("@A@", ctx.a)
    return text.replace("@P@", p), kernel_name(list(widths)).replace("@P@", p)


def _kernel_stack(widths: Any) -> int:
    """Stack bytes of one fixed-width kernel call (its scratch arrays, double)."""
    hid = list(widths)[1:-1]
    return 8 * (6 * sum(hid) + 2 * max(hid, default=1) + 64)


def _net_sizes(nets: list[MLPWeights]) -> tuple[int, int, int]:
    """(widest hidden layer, largest Σ hidden widths, widest input) over ``nets``."""
    maxw = max([max(n.widths[1:-1], default=1) for n in nets] + [max(n.widths) for n in nets])
    sumw = max(sum(n.widths[1:-1]) for n in nets)
    maxin = max(n.n_in for n in nets)
    return maxw, sumw, maxin


# --------------------------------------------------------------------------- file framing


def _identity_lines(model: Any, model_sha: str, ctx: _Ctx, form_desc: str) -> tuple[str, str]:
    """(comment block, #define block) of the model's identity."""
    p = ctx.prefix
    meta = model.meta
    units = meta.get("units", {}) or {}
    margin = getattr(model, "margin", None)
    pair_sha = getattr(model, "pair_set_sha256", None) or ""
    lo, hi = np.asarray(model.q_low), np.asarray(model.q_high)
    rng = "\n".join(f" *   {j:2d} {name:<24} [{lo[j]: .6f}, {hi[j]: .6f}]"
                    for j, name in enumerate(model.joint_names))
    name = Path(str(model.path)).name if model.path is not None else "(in memory)"
    cmt = [
        f"/* {p}: generated by boundary_learn (boundary-learn export c) — do not edit; regenerate.",
        " *",
        f" * model file        {name}",
        f" * model sha256      {model_sha}",
        f" * kind / form       {meta.get('kind')} / {meta.get('form', '')} — {form_desc}",
        f" * robot             {model.robot_name}",
        f" * URDF sha256       {model.urdf_sha256}",
        f" * pair-set sha256   {pair_sha or '(not recorded / not pair dependent)'}",
        f" * joints (q order)  {', '.join(model.joint_names)}",
        *[f" * units.{k:<11} {v}" for k, v in units.items()],
        *([f" * margin ε          {margin!r} (the evaluator's default: certified margin, else "
           "the zero-FNR margin)"] if margin is not None else []),
        " * trained joint range (q outside it: extrapolation; see P_in_range):",
        rng,
        f" * scalar type       {ctx.t} = {'float' if ctx.single else 'double'}",
        f" * generator         boundary_learn.export.c v{GENERATOR_VERSION}, toolkit "
        f"{__version__}",
        " */",
    ]
    d = [
        f"#define {p}_MODEL_SHA256 {_cstr(model_sha)}",
        f"#define {p}_MODEL_FILE {_cstr(name)}",
        f"#define {p}_KIND {_cstr(str(meta.get('kind')))}",
        f"#define {p}_FORM {_cstr(str(meta.get('form', '')))}",
        f"#define {p}_ROBOT_NAME {_cstr(model.robot_name)}",
        f"#define {p}_URDF_SHA256 {_cstr(model.urdf_sha256)}",
        f"#define {p}_PAIR_SET_SHA256 {_cstr(pair_sha)}",
        f"#define {p}_GENERATOR_VERSION {_cstr(GENERATOR_VERSION)}",
        f"#define {p}_TOOLKIT_VERSION {_cstr(__version__)}",
        f"#define {p}_SCALAR {_cstr('float' if ctx.single else 'double')}",
        f"#define {p}_N_JOINTS {model.n_joints}",
        *[f"#define {p}_UNITS_{re.sub(r'[^0-9A-Za-z]', '_', k).upper()} {_cstr(str(v))}"
          for k, v in units.items()],
    ]
    if margin is not None:
        d.append(f"#define {p}_MARGIN {_dlit(float(margin))}")
    body = [cmt[0]] + [_comment(c) for c in cmt[1:-1]] + [cmt[-1]]
    return "\n".join(body) + "\n", "\n".join(d)


def _identity_source(model: Any, ctx: _Ctx) -> str:
    p, t = ctx.prefix, ctx.t
    n = model.n_joints
    names = ", ".join(_cstr(s) for s in model.joint_names)
    lo = ", ".join(_dlit(float(v)) for v in model.q_low)
    hi = ", ".join(_dlit(float(v)) for v in model.q_high)
    return (
        f"const char *const {p}_joint_names[{n}] = {{{names}}};\n"
        f"const double {p}_q_low[{n}] = {{{lo}}};\n"
        f"const double {p}_q_high[{n}] = {{{hi}}};\n"
        f"\nint {p}_in_range(const {t} *q)\n{{\n    int j;\n"
        f"    for (j = 0; j < {n}; ++j)\n"
        f"        if (!((double)q[j] >= {p}_q_low[j] && (double)q[j] <= {p}_q_high[j])) "
        "return 0;\n    return 1;\n}\n"
    )


def _header(ctx: _Ctx, comment: str, defines: str, decls: str, extra_defines: str = "") -> str:
    p = ctx.prefix
    guard = f"{p.upper()}_H_"
    return (
        f"{comment}\n#ifndef {guard}\n#define {guard}\n\n#include <stddef.h>\n\n"
        f"#ifdef __cplusplus\nextern \"C\" {{\n#endif\n\n"
        f"typedef {'float' if ctx.single else 'double'} {p}_real;\n\n{defines}\n{extra_defines}\n"
        f"/* joint names in the order of q; the trained range [q_low, q_high] (rad; m) */\n"
        f"extern const char *const {p}_joint_names[{p}_N_JOINTS];\n"
        f"extern const double {p}_q_low[{p}_N_JOINTS];\n"
        f"extern const double {p}_q_high[{p}_N_JOINTS];\n\n"
        f"/* 1 if q lies inside the trained joint range, else 0 */\n"
        f"int {p}_in_range(const {p}_real *q);\n\n{decls}\n"
        f"#ifdef __cplusplus\n}}\n#endif\n\n#endif /* {guard} */\n"
    )


def _prelude(ctx: _Ctx) -> str:
    p = ctx.prefix
    return (f'#include "{p}.h"\n\n#include <math.h>\n\n'
            f"/* arithmetic in double; {p}_real ({'float' if ctx.single else 'double'}) for the "
            "weights and the interface */\n"
            f"typedef double {p}_acc;\n\n")


def _source_prelude(ctx: _Ctx, maxw: int, sumw: int, maxin: int, fwd_rows: int,
                    with_fwd: bool) -> str:
    p = ctx.prefix
    core = CORE.replace("@W@", f"{p}_real").replace("@A@", f"{p}_acc").replace("@P@", p)
    i_net1 = core.index("/* One-output network at x")
    i_fwd = core.index("/* Second-order forward mode over R")
    # only the routines the form uses (no unused static functions)
    core = core[:i_net1] + (core[i_fwd:] if with_fwd else core[i_net1:i_fwd])
    return (
        _prelude(ctx) +
        f"#define {p}_TANH tanh\n#define {p}_EXP exp\n#define {p}_SQRT sqrt\n"
        f"#define {p}_SIN sin\n#define {p}_COS cos\n"
        f"#define {p}_MAXW {maxw}\n#define {p}_SUMW {sumw}\n#define {p}_MAXIN {maxin}\n"
        f"#define {p}_FWD_ROWS {fwd_rows}\n"
        f"{core}\n"
    )


def _sca_decls(ctx: _Ctx) -> str:
    p, t = ctx.prefix, ctx.t
    return f"""/* Γ(q). q: {p}_N_JOINTS values (rad; m for prismatic joints). */
{t} {p}_value(const {t} *q);
/* Γ(q) and ∇Γ (grad: {p}_N_JOINTS, units of Γ per rad). */
{t} {p}_value_gradient(const {t} *q, {t} *grad);
/* Γ, ∇Γ and ∇²Γ (hess: {p}_N_JOINTS², row-major, symmetric). */
{t} {p}_value_gradient_hessian(const {t} *q, {t} *grad, {t} *hess);
/* Γ, ∇Γ and the curvature q̇ᵀ∇²Γ q̇ along dq (what an exponential CBF needs); no Hessian. */
{t} {p}_directional(const {t} *q, const {t} *dq, {t} *grad, {t} *curvature);
/* The same over `count` configurations (q, dq: count x {p}_N_JOINTS; outputs per row). */
void {p}_value_batch(size_t count, const {t} *q, {t} *value);
void {p}_value_gradient_batch(size_t count, const {t} *q, {t} *value, {t} *grad);
void {p}_value_gradient_hessian_batch(size_t count, const {t} *q, {t} *value, {t} *grad,
                                      {t} *hess);
void {p}_directional_batch(size_t count, const {t} *q, const {t} *dq, {t} *value, {t} *grad,
                           {t} *curvature);
"""


def _sca_batch(ctx: _Ctx) -> str:
    p, t = ctx.prefix, ctx.t
    n = f"{p}_N_JOINTS"
    return f"""
void {p}_value_batch(size_t count, const {t} *q, {t} *value)
{{
    size_t i;
    for (i = 0; i < count; ++i) value[i] = {p}_value(q + i * {n});
}}

void {p}_value_gradient_batch(size_t count, const {t} *q, {t} *value, {t} *grad)
{{
    size_t i;
    for (i = 0; i < count; ++i) value[i] = {p}_value_gradient(q + i * {n}, grad + i * {n});
}}

void {p}_value_gradient_hessian_batch(size_t count, const {t} *q, {t} *value, {t} *grad,
                                      {t} *hess)
{{
    size_t i;
    for (i = 0; i < count; ++i)
        value[i] = {p}_value_gradient_hessian(q + i * {n}, grad + i * {n},
                                              hess + i * {n} * {n});
}}

void {p}_directional_batch(size_t count, const {t} *q, const {t} *dq, {t} *value, {t} *grad,
                           {t} *curvature)
{{
    size_t i;
    for (i = 0; i < count; ++i)
        value[i] = {p}_directional(q + i * {n}, dq + i * {n}, grad + i * {n}, curvature + i);
}}
"""


def _jsdf_decls(ctx: _Ctx) -> str:
    p, t = ctx.prefix, ctx.t
    return f"""/* Γᵢ(q, x) (m) for every link i at K points x (K x 3, m, world frame) of one
   configuration q ({p}_N_JOINTS values). value: K x {p}_N_LINKS. */
void {p}_value(const {t} *q, size_t k, const {t} *x, {t} *value);
/* ... and ∂Γ/∂q (grad: K x {p}_N_LINKS x {p}_N_JOINTS, m per rad). */
void {p}_value_gradient(const {t} *q, size_t k, const {t} *x, {t} *value, {t} *grad);
/* ... and ∂²Γ/∂q² (hess: K x {p}_N_LINKS x {p}_N_JOINTS², row-major). */
void {p}_value_gradient_hessian(const {t} *q, size_t k, const {t} *x, {t} *value, {t} *grad,
                                {t} *hess);
/* Γ, ∂Γ/∂q and the curvature q̇ᵀ(∂²Γ/∂q²)q̇ along dq (curvature: K x {p}_N_LINKS, m/s² for dq in
   rad/s); no Hessian is formed. */
void {p}_directional(const {t} *q, const {t} *dq, size_t k, const {t} *x, {t} *value,
                     {t} *grad, {t} *curvature);
/* Batched: row i pairs q[i] ({p}_N_JOINTS) with the point x[i] (3); outputs per row as above
   with K = 1. */
void {p}_value_batch(size_t count, const {t} *q, const {t} *x, {t} *value);
void {p}_value_gradient_batch(size_t count, const {t} *q, const {t} *x, {t} *value, {t} *grad);
void {p}_value_gradient_hessian_batch(size_t count, const {t} *q, const {t} *x, {t} *value,
                                      {t} *grad, {t} *hess);
void {p}_directional_batch(size_t count, const {t} *q, const {t} *dq, const {t} *x, {t} *value,
                           {t} *grad, {t} *curvature);
"""


def _jsdf_entry_points(ctx: _Ctx, eval_fn: str) -> str:
    """Public JSDF functions over ``eval_fn(q, dq, k, x, value, grad, curv, hess)``."""
    p, t = ctx.prefix, ctx.t
    n, nl = f"{p}_N_JOINTS", f"{p}_N_LINKS"
    return f"""
void {p}_value(const {t} *q, size_t k, const {t} *x, {t} *value)
{{ {eval_fn}(q, 0, k, x, value, 0, 0, 0); }}

void {p}_value_gradient(const {t} *q, size_t k, const {t} *x, {t} *value, {t} *grad)
{{ {eval_fn}(q, 0, k, x, value, grad, 0, 0); }}

void {p}_value_gradient_hessian(const {t} *q, size_t k, const {t} *x, {t} *value, {t} *grad,
                                {t} *hess)
{{ {eval_fn}(q, 0, k, x, value, grad, 0, hess); }}

void {p}_directional(const {t} *q, const {t} *dq, size_t k, const {t} *x, {t} *value,
                     {t} *grad, {t} *curvature)
{{ {eval_fn}(q, dq, k, x, value, grad, curvature, 0); }}

void {p}_value_batch(size_t count, const {t} *q, const {t} *x, {t} *value)
{{
    size_t i;
    for (i = 0; i < count; ++i) {eval_fn}(q + i * {n}, 0, 1, x + 3 * i, value + i * {nl}, 0, 0, 0);
}}

void {p}_value_gradient_batch(size_t count, const {t} *q, const {t} *x, {t} *value, {t} *grad)
{{
    size_t i;
    for (i = 0; i < count; ++i)
        {eval_fn}(q + i * {n}, 0, 1, x + 3 * i, value + i * {nl}, grad + i * {nl} * {n}, 0, 0);
}}

void {p}_value_gradient_hessian_batch(size_t count, const {t} *q, const {t} *x, {t} *value,
                                      {t} *grad, {t} *hess)
{{
    size_t i;
    for (i = 0; i < count; ++i)
        {eval_fn}(q + i * {n}, 0, 1, x + 3 * i, value + i * {nl}, grad + i * {nl} * {n}, 0,
                  hess + i * {nl} * {n} * {n});
}}

void {p}_directional_batch(size_t count, const {t} *q, const {t} *dq, const {t} *x, {t} *value,
                           {t} *grad, {t} *curvature)
{{
    size_t i;
    for (i = 0; i < count; ++i)
        {eval_fn}(q + i * {n}, dq + i * {n}, 1, x + 3 * i, value + i * {nl},
                  grad + i * {nl} * {n}, curvature + i * {nl}, 0);
}}
"""


# --------------------------------------------------------------------------- forms


@dataclass
class _Parts:
    form_desc: str
    decls: str
    extra_defines: str
    body: str
    stack_bytes: int
    n_links: int = 0

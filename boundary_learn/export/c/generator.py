"""Generate a C99 header + source evaluating an exported boundary model (no allocation, libm only).

One registry entry per model *form* (:data:`GENERATORS`): a new form adds one generator. Each
generator reads the numpy evaluator of :func:`boundary_learn.export.load_model` /
:func:`~boundary_learn.export.svm.load_svm` — the very object the controller uses, with its
precomputed tables (e.g. the structured JSDF's collapsed forward kinematics) — and writes C that
reproduces its numbers:

``sca_mlp``
    Tanh-MLP SCA of any width/depth (classification and distance forms): Γ(q) = net(q), q in rad.
``sca_svm``
    RBF-SVM SCA: u = (q − c) ⊘ s, Γ = Σᵢ αᵢ exp(−γ‖u − uᵢ‖²) + b
    (:mod:`~boundary_learn.export.svm`).
``sca_pairwise``
    One Tanh head per checked link pair on the pair's relative pose (top 3×4 block of
    T_a⁻¹T_b, closed-form FK), Γ = smooth minimum (log-sum-exp, τ) of head − certified pair margin
    (:mod:`~boundary_learn.export.pairwise`; generator :mod:`~boundary_learn.export.c.pairwise`).
    Also ``P_pair_values(q, value[P])`` (per-pair head distances) and the pair table
    (``P_pair_link_a``/``_b``, ``P_pair_margin``, ``P_N_PAIRS``, ``P_SMOOTH_MIN_TAU``).
``jsdf_structured``
    Per-link SDF networks composed with the closed-form FK stored in the model file,
    Γᵢ(q, x) = netᵢ(pᵢ) + bᵢ(pᵢ), pᵢ = Rᵢ(q)ᵀ(x − tᵢ(q)) (m); q-derivatives by the chain rule
    through FK exactly as :mod:`~boundary_learn.export.jsdf` documents.
``jsdf_monolithic``
    One Tanh MLP on e = [sin q, cos q, x] → all links; forward mode through the encoding.

Every generated pair of files carries the model's identity as ``#define`` constants and in a
comment block: the SHA-256 of the model file's bytes (a changed weight changes it), robot name,
joint order, URDF and pair-set hashes, units, certified margin, the joint range the model was
trained on, the scalar type and :data:`GENERATOR_VERSION`.

Functions (``P`` = the prefix; ``T`` = ``P_real``, ``double`` or ``float``; arrays row-major):

SCA (n joints)
    ``T P_value(q)``; ``T P_value_gradient(q, grad[n])``;
    ``T P_value_gradient_hessian(q, grad[n], hess[n·n])``;
    ``T P_directional(q, dq, grad[n], *curvature)`` — Γ, ∇Γ and q̇ᵀ∇²Γq̇ (what the ECBF needs),
    by second-order forward mode, never forming the Hessian;
    ``*_batch(count, …)`` versions over ``count`` rows.
JSDF (L links, K points x (K·3) per configuration)
    ``P_value(q, K, x, value[K·L])``, ``P_value_gradient(…, grad[K·L·n])``,
    ``P_value_gradient_hessian(…, hess[K·L·n·n])``, ``P_directional(q, dq, K, x, value, grad,
    curvature[K·L])``; ``*_batch(count, q[count·n], x[count·3], …)`` pair each row with one point.
Both
    ``int P_in_range(q)``: 1 when q lies inside the trained joint range (the numpy evaluator's
    ``check_limits`` test), else 0.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.errors import ConfigError
from boundary_learn.export.c.common import (
    FLOAT_TYPES,
    GENERATOR_VERSION,
    CodegenError,
    GeneratedCode,
    _array,
    _check_prefix,
    _Ctx,
    _dlit,
    _header,
    _identity_lines,
    _identity_source,
    _int_array,
    _jsdf_decls,
    _jsdf_entry_points,
    _kernel_net_block,
    _kernel_stack,
    _kernel_text,
    _net_block,
    _net_sizes,
    _Parts,
    _prelude,
    _sca_batch,
    _sca_decls,
    _source_prelude,
    sanitize_prefix,
)
from boundary_learn.export.c.pairwise import gen_sca_pairwise
from boundary_learn.export.tanh_core import MLPWeights

__all__ = [
    "FLOAT_TYPES",
    "GENERATORS",
    "GENERATOR_VERSION",
    "CodegenError",
    "GeneratedCode",
    "form_key",
    "generate",
    "sanitize_prefix",
]

def _periodic_sca_body(model: Any, ctx: _Ctx) -> str:
    """``P_sca`` for a network on periodic input features u = φ(q) (see
    :mod:`boundary_learn.export.input_map`): u, u̇, ü from q, q̇; the network's value, ∇_u,
    u̇ᵀ∇²_u u̇ and ∇²_u; pulled back to q (∇_q = Jᵀ∇_u, curvature + ∇_u·ü, ∇²_q = Jᵀ∇²_u J +
    the diagonal sin/cos terms). J has one non-zero per row: column COL[r], factor from q."""
    im = model.input_map
    p, t, a = ctx.prefix, ctx.t, ctx.a
    n, m, nl, np_ = im.n, im.m, int(im.linear.size), im.n_periodic
    lin = [int(j) for j in im.linear]
    per = [int(j) for j in im.periodic]
    ktext, kfn = _kernel_text(ctx, model.net.widths)
    body = _kernel_net_block(ctx, f"{p}_NET", model.net) + ktext
    body += _int_array(f"{p}_COL", lin + per + per)
    body += f"""
/* periodic inputs: u = [q_linear ({nl}), sin q_periodic ({np_}), cos q_periodic ({np_})] */
static {a} {p}_sca(const {t} *q, const {t} *dq, {t} *grad, {t} *curv, {t} *hess)
{{
    {a} x[{m}], dx[{m}], ddx[{m}], jc[{m}], g[{m}], h[{m * m}], c = 0, y;
    int r, r2, j;
    for (r = 0; r < {m}; ++r) {{
        const int col = {p}_COL[r];
        const {a} qj = q[col], dj = dq ? dq[col] : 0;
        if (r < {nl}) {{ x[r] = qj; jc[r] = 1; ddx[r] = 0; }}
        else if (r < {nl + np_}) {{
            x[r] = {p}_SIN(qj); jc[r] = {p}_COS(qj); ddx[r] = -x[r] * dj * dj;
        }} else {{
            x[r] = {p}_COS(qj); jc[r] = -{p}_SIN(qj); ddx[r] = -x[r] * dj * dj;
        }}
        dx[r] = jc[r] * dj;
    }}
    y = hess ? {p}_net1(&{p}_NET, x, 0, g, 0, h)
             : {kfn}(&{p}_NETK, x, dq ? dx : 0, (grad || dq) ? g : 0, &c);
    if (grad) {{
        for (j = 0; j < {n}; ++j) grad[j] = 0;
        for (r = 0; r < {m}; ++r) grad[{p}_COL[r]] += ({t})(jc[r] * g[r]);
    }}
    if (curv) {{
        for (r = {nl}; r < {m}; ++r) c += g[r] * ddx[r];
        *curv = ({t})c;
    }}
    if (hess) {{
        {a} hq[{n * n}];
        for (j = 0; j < {n * n}; ++j) hq[j] = 0;
        for (r = 0; r < {m}; ++r)
            for (r2 = 0; r2 < {m}; ++r2)
                hq[{n} * {p}_COL[r] + {p}_COL[r2]] += jc[r] * h[{m} * r + r2] * jc[r2];
        for (r = {nl}; r < {m}; ++r)  /* ∂²(sin q)/∂q² = −sin q, ∂²(cos q)/∂q² = −cos q */
            hq[({n} + 1) * {p}_COL[r]] -= x[r] * g[r];
        for (j = 0; j < {n * n}; ++j) hess[j] = ({t})hq[j];
    }}
    return y;
}}
"""
    return body


def _gen_sca_mlp(model: Any, ctx: _Ctx) -> _Parts:
    net: MLPWeights = model.net
    p, t = ctx.prefix, ctx.t
    maxw, sumw, maxin = _net_sizes([net])
    body = _source_prelude(ctx, maxw, sumw, maxin, 1, with_fwd=False)
    n = net.n_in
    a = ctx.a
    if getattr(model, "input_map", None) is not None:
        body += _net_block(ctx, f"{p}_NET", net) + _periodic_sca_body(model, ctx)
        body += _sca_entry_points(ctx) + _sca_batch(ctx)
        size = 8
        stack = (size * (3 * (sumw + 1) + 6 * maxw + 3 * maxw * maxin + 8 * n * n)
                 + _kernel_stack(net.widths))
        return _Parts(f"Tanh MLP {'-'.join(map(str, net.widths))} on periodic inputs "
                      f"(sin, cos of joints {list(model.input_map.periodic)})",
                      _sca_decls(ctx), "", body, stack)
    ktext, kfn = _kernel_text(ctx, net.widths)
    body += _net_block(ctx, f"{p}_NET", net) + _kernel_net_block(ctx, f"{p}_NET", net) + ktext
    body += f"""
static {a} {p}_sca(const {t} *q, const {t} *dq, {t} *grad, {t} *curv, {t} *hess)
{{
    {a} x[{n}], dx[{n}], g[{n}], h[{n * n}], c = 0, y;
    int j;
    for (j = 0; j < {n}; ++j) {{ x[j] = q[j]; dx[j] = dq ? dq[j] : 0; }}
    y = hess ? {p}_net1(&{p}_NET, x, 0, grad ? g : 0, 0, h)
             : {kfn}(&{p}_NETK, x, dq ? dx : 0, (grad || dq) ? g : 0, &c);
    if (grad) for (j = 0; j < {n}; ++j) grad[j] = ({t})g[j];
    if (curv) *curv = ({t})c;
    if (hess) for (j = 0; j < {n * n}; ++j) hess[j] = ({t})h[j];
    return y;
}}
""" + _sca_entry_points(ctx) + _sca_batch(ctx)
    size = 8  # scratch arithmetic is double in both variants
    stack = size * (3 * (sumw + 1) + 6 * maxw + 3 * maxw * maxin) + _kernel_stack(net.widths)
    return _Parts(f"Tanh MLP {'-'.join(map(str, net.widths))}", _sca_decls(ctx), "", body, stack)


def _sca_entry_points(ctx: _Ctx) -> str:
    """The public single-q SCA functions over ``P_sca``."""
    p, t = ctx.prefix, ctx.t
    return f"""
{t} {p}_value(const {t} *q) {{ return ({t}){p}_sca(q, 0, 0, 0, 0); }}

{t} {p}_value_gradient(const {t} *q, {t} *grad) {{ return ({t}){p}_sca(q, 0, grad, 0, 0); }}

{t} {p}_value_gradient_hessian(const {t} *q, {t} *grad, {t} *hess)
{{ return ({t}){p}_sca(q, 0, grad, 0, hess); }}

{t} {p}_directional(const {t} *q, const {t} *dq, {t} *grad, {t} *curvature)
{{ return ({t}){p}_sca(q, dq, grad, curvature, 0); }}
"""


_SVM_BLOCK = 64


def _gen_sca_svm(model: Any, ctx: _Ctx) -> _Parts:
    p, t = ctx.prefix, ctx.t
    n = model.n_joints
    m = model.support.shape[0]
    a = ctx.a
    body = (_prelude(ctx) + f"#define {p}_EXP exp\n#define {p}_M {m}\n"
            f"#define {p}_BLOCK {_SVM_BLOCK}\n\n")
    body += _array(t, f"{p}_SUPPORT", np.ascontiguousarray(model.support.T), ctx.single)
    body += _array(t, f"{p}_ALPHA", model.alpha, ctx.single)
    body += _array(a, f"{p}_CENTER", model.center)
    body += _array(a, f"{p}_SCALE", model.scale)
    body += f"static const {a} {p}_GAMMA = {_dlit(model.gamma)};\n"
    body += f"static const {a} {p}_INTERCEPT = {_dlit(model.intercept)};\n"
    body += f"""
/* u = (q − c) ⊘ s, dᵢ = u − uᵢ, wᵢ = αᵢ exp(−γ‖dᵢ‖²): Γ = Σ wᵢ + b, ∇Γ = −2γ Σ wᵢ dᵢ ⊘ s,
   ∇²Γ = Σ wᵢ (4γ² dᵢdᵢᵀ − 2γ I) ⊘ (s sᵀ), q̇ᵀ∇²Γq̇ = Σ wᵢ (4γ² (dᵢ·v)² − 2γ‖v‖²), v = q̇ ⊘ s.
   Support vectors stored per coordinate ({n} x {m}) so the kernel loop runs over vectors. */
static {a} {p}_svm(const {t} *q, const {t} *dq, {t} *grad, {t} *curv, {t} *hess)
{{
    {a} u[{n}], v[{n}], ga[{n}], hh[{n} * {n}], wsum = 0, c1 = 0, vv = 0;
    const {a} g = {p}_GAMMA;
    int j, l, blk;
    for (j = 0; j < {n}; ++j) {{
        u[j] = (q[j] - {p}_CENTER[j]) / {p}_SCALE[j];
        v[j] = dq ? dq[j] / {p}_SCALE[j] : 0;
        vv += v[j] * v[j];
        ga[j] = 0;
    }}
    for (j = 0; j < {n} * {n}; ++j) hh[j] = 0;
    for (blk = 0; blk < {p}_M; blk += {p}_BLOCK) {{
        {a} d2[{p}_BLOCK], w[{p}_BLOCK], pr[{p}_BLOCK];
        const int nb = {p}_M - blk < {p}_BLOCK ? {p}_M - blk : {p}_BLOCK;
        int i;
        for (i = 0; i < nb; ++i) {{ d2[i] = 0; pr[i] = 0; }}
        for (j = 0; j < {n}; ++j) {{
            const {t} *restrict s = {p}_SUPPORT + (long)j * {p}_M + blk;
            const {a} uj = u[j], vj = v[j];
            for (i = 0; i < nb; ++i) {{
                const {a} d = uj - s[i];
                d2[i] += d * d;
                pr[i] += d * vj;
            }}
        }}
        for (i = 0; i < nb; ++i) {{
            w[i] = {p}_ALPHA[blk + i] * {p}_EXP(-g * d2[i]);
            wsum += w[i];
        }}
        if (grad || hess) {{
            for (j = 0; j < {n}; ++j) {{
                const {t} *restrict s = {p}_SUPPORT + (long)j * {p}_M + blk;
                const {a} uj = u[j];
                {a} acc = 0;
                for (i = 0; i < nb; ++i) acc += w[i] * (uj - s[i]);
                ga[j] += acc;
            }}
        }}
        if (curv) for (i = 0; i < nb; ++i) c1 += w[i] * pr[i] * pr[i];
        if (hess) {{
            for (j = 0; j < {n}; ++j) {{
                const {t} *restrict sj = {p}_SUPPORT + (long)j * {p}_M + blk;
                for (l = 0; l <= j; ++l) {{
                    const {t} *restrict sl = {p}_SUPPORT + (long)l * {p}_M + blk;
                    const {a} uj = u[j], ul = u[l];
                    {a} acc = 0;
                    for (i = 0; i < nb; ++i) acc += w[i] * (uj - sj[i]) * (ul - sl[i]);
                    hh[j * {n} + l] += acc;
                }}
            }}
        }}
    }}
    if (grad) for (j = 0; j < {n}; ++j) grad[j] = -2 * g * ga[j] / {p}_SCALE[j];
    if (curv) *curv = 4 * g * g * c1 - 2 * g * vv * wsum;
    if (hess)
        for (j = 0; j < {n}; ++j)
            for (l = 0; l <= j; ++l) {{
                const {a} h = (4 * g * g * hh[j * {n} + l] - (j == l ? 2 * g * wsum : 0))
                              / ({p}_SCALE[j] * {p}_SCALE[l]);
                hess[j * {n} + l] = h;
                hess[l * {n} + j] = h;
            }}
    return wsum + {p}_INTERCEPT;
}}

{t} {p}_value(const {t} *q) {{ return ({t}){p}_svm(q, 0, 0, 0, 0); }}
{t} {p}_value_gradient(const {t} *q, {t} *grad) {{ return ({t}){p}_svm(q, 0, grad, 0, 0); }}
{t} {p}_value_gradient_hessian(const {t} *q, {t} *grad, {t} *hess)
{{ return ({t}){p}_svm(q, 0, grad, 0, hess); }}
{t} {p}_directional(const {t} *q, const {t} *dq, {t} *grad, {t} *curvature)
{{ return ({t}){p}_svm(q, dq, grad, curvature, 0); }}
""" + _sca_batch(ctx)
    size = 8  # scratch arithmetic is double in both variants
    stack = size * (3 * _SVM_BLOCK + 4 * n + n * n + 8)
    return _Parts(f"RBF SVM, {m} support vectors", _sca_decls(ctx), "", body, stack)


def _gen_jsdf_structured(model: Any, ctx: _Ctx) -> _Parts:
    """Per-link networks + closed-form FK, from the evaluator's precomputed kernel tables
    (:class:`~boundary_learn.export.jsdf._DirectionalKernel`: fixed joints collapsed, joints in
    FK order)."""
    from boundary_learn.robot.kinematics import PRISMATIC, REVOLUTE

    dk = model._dk
    p, t, a = ctx.prefix, ctx.t, ctx.a
    n, nl = model.n_joints, model.n_links
    tree = model.tree
    jl = model.joint_link
    order = np.asarray(dk.order, dtype=np.int64)
    jt = tree.joint_type[jl[order]]
    if np.any((jt != REVOLUTE) & (jt != PRISMATIC)):
        raise CodegenError("structured JSDF: actuated joints must be revolute or prismatic")
    basis = np.asarray(dk.basis).reshape(n, 3, 4, 4)[:, :, :3, :]  # (n, 3, 3, 4): rows of 3x4
    axis = np.ascontiguousarray(tree.axis[jl[order]])
    # link poses: pose(anchor) · const (first 3 rows, 4 columns)
    const = np.asarray(dk.link_const)[:, :3, :4]
    anchor = np.asarray(dk.link_anchor, dtype=np.int64) - 1  # FK position, −1: world
    mask = np.asarray(dk.mask)  # (L, n) in FK order
    base = np.asarray(model.base)
    base_on = np.asarray(model.base_on)
    maxw, sumw, maxin = _net_sizes(model.nets)
    body = _source_prelude(ctx, maxw, sumw, maxin, 1, with_fwd=False)
    for i, net in enumerate(model.nets):
        body += _net_block(ctx, f"{p}_NET{i}", net) + _kernel_net_block(ctx, f"{p}_NET{i}", net)
    body += f"static const {p}_net *const {p}_NETS[{nl}] = {{" + ", ".join(
        f"&{p}_NET{i}" for i in range(nl)) + "};\n"
    body += f"static const {p}_net *const {p}_NETSK[{nl}] = {{" + ", ".join(
        f"&{p}_NET{i}K" for i in range(nl)) + "};\n"
    shapes = sorted({tuple(int(w) for w in net.widths) for net in model.nets})
    kfns = []
    for shp in shapes:
        ktext, kfn = _kernel_text(ctx, shp)
        body += ktext
        kfns.append(kfn)
    shape_of = [shapes.index(tuple(int(w) for w in net.widths)) for net in model.nets]
    if len(shapes) == 1:
        kcall = f"{kfns[0]}({p}_NETSK[i], pl, dq ? pd : 0, (grad || curv) ? gp : 0, &cn)"
    else:
        body += _int_array(f"{p}_SHAPE", shape_of)
        cases = "\n".join(f"    case {j}: return {f}({p}_NETSK[i], x, xd, g, curv);"
                          for j, f in enumerate(kfns[:-1]))
        body += (f"\n/* link i's network through the kernel of its widths */\n"
                 f"static {a} {p}_knet(int i, const {a} *x, const {a} *xd, {a} *g, {a} *curv)\n"
                 f"{{\n    switch ({p}_SHAPE[i]) {{\n{cases}\n    default: break;\n    }}\n"
                 f"    return {kfns[-1]}({p}_NETSK[i], x, xd, g, curv);\n}}\n")
        kcall = f"{p}_knet(i, pl, dq ? pd : 0, (grad || curv) ? gp : 0, &cn)"
    body += _int_array(f"{p}_ORDER", order)  # FK position → joint index
    body += _int_array(f"{p}_PAR", dk.par)  # parent anchor FK position (−1: world)
    body += _int_array(f"{p}_REV", (jt == REVOLUTE).astype(int))
    body += _array(ctx.a, f"{p}_OFFSET", dk.offset)
    body += _array(ctx.a, f"{p}_BASIS", basis)
    body += _array(ctx.a, f"{p}_AXIS", axis)
    body += _int_array(f"{p}_ANCHOR", anchor)
    body += _array(ctx.a, f"{p}_LCONST", const)
    body += _array(ctx.a, f"{p}_MASK", mask)
    body += _int_array(f"{p}_BASE_ON", (base_on > 0).astype(int))
    body += _array(ctx.a, f"{p}_BASE", base)
    sq = "sqrt"
    body += f"""
typedef struct {{
    {a} rot[{n}][9], org[{n}][3], om[{n}][3];   /* moved joint frames (FK order), world axes */
    {a} lr[{nl}][9], lt[{nl}][3];              /* link poses R_i (row-major), t_i */
}} {p}_fk_t;

/* 3x4 affine product c = a · b (rows of [R | t]). */
static void {p}_aff(const {a} *a, const {a} *b, {a} *c)
{{
    int r, k;
    for (r = 0; r < 3; ++r) {{
        for (k = 0; k < 4; ++k)
            c[4 * r + k] = a[4 * r] * b[k] + a[4 * r + 1] * b[4 + k] + a[4 * r + 2] * b[8 + k]
                           + (k == 3 ? a[4 * r + 3] : 0);
    }}
}}

/* Forward kinematics: local_p = B0 + a B1 + b B2 (revolute a = sin θ, b = 1 − cos θ; prismatic
   a = θ, b = 0), pose_p = pose_par(p) · local_p; link pose = pose_anchor · const. */
static void {p}_fk(const {t} *q, {p}_fk_t *f)
{{
    {a} pose[{n}][12];
    int j, i, r;
    for (j = 0; j < {n}; ++j) {{
        const {a} th = q[{p}_ORDER[j]] + {p}_OFFSET[j];
        const {a} a = {p}_REV[j] ? {p}_SIN(th) : th;
        const {a} b = {p}_REV[j] ? 1 - {p}_COS(th) : 0;
        const {a} *bs = {p}_BASIS + 36 * j;
        {a} loc[12];
        for (r = 0; r < 12; ++r) loc[r] = bs[r] + a * bs[12 + r] + b * bs[24 + r];
        if ({p}_PAR[j] < 0) {{
            for (r = 0; r < 12; ++r) pose[j][r] = loc[r];
        }} else {{
            {p}_aff(pose[{p}_PAR[j]], loc, pose[j]);
        }}
        for (r = 0; r < 3; ++r) {{
            f->rot[j][3 * r] = pose[j][4 * r];
            f->rot[j][3 * r + 1] = pose[j][4 * r + 1];
            f->rot[j][3 * r + 2] = pose[j][4 * r + 2];
            f->org[j][r] = pose[j][4 * r + 3];
            f->om[j][r] = pose[j][4 * r] * {p}_AXIS[3 * j]
                          + pose[j][4 * r + 1] * {p}_AXIS[3 * j + 1]
                          + pose[j][4 * r + 2] * {p}_AXIS[3 * j + 2];
        }}
    }}
    for (i = 0; i < {nl}; ++i) {{
        {a} lp[12];
        const {a} *c = {p}_LCONST + 12 * i;
        if ({p}_ANCHOR[i] < 0) {{
            for (r = 0; r < 12; ++r) lp[r] = c[r];
        }} else {{
            {p}_aff(pose[{p}_ANCHOR[i]], c, lp);
        }}
        for (r = 0; r < 3; ++r) {{
            f->lr[i][3 * r] = lp[4 * r];
            f->lr[i][3 * r + 1] = lp[4 * r + 1];
            f->lr[i][3 * r + 2] = lp[4 * r + 2];
            f->lt[i][r] = lp[4 * r + 3];
        }}
    }}
}}

static void {p}_cross(const {a} *a, const {a} *b, {a} *c)
{{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}}

/* One point x for all links (see boundary_learn.export.jsdf): pᵢ = Rᵢᵀ(x − tᵢ); Uⱼ = ωⱼ × (x − oⱼ)
   (prismatic: ωⱼ); ∂Γᵢ/∂qⱼ = −gwᵢ·Uⱼ (gw = Rᵢ∇ₚ); along q̇: ṗʷ = −Σⱼ Mᵢⱼ q̇ⱼUⱼ and
   cᵢ = ṗᵀ∇²ₚsdf ṗ + gw·Σₐ Mᵢₐ q̇ₐ ωₐ × (Vₐ + 2 Σ_(b strict ancestor of a) V_b), V = q̇U;
   Hessian: Jₚᵀ∇²ₚJₚ + gw·(ω_a × U_b) (a the later joint, revolute). */
static void {p}_point(const {p}_fk_t *f, const {t} *dq, const {t} *x, {t} *val, {t} *grad,
                      {t} *curv, {t} *hess)
{{
    {a} U[{n}][3], V[{n}][3], anc[{n}][3], T[{n}][3];
    int i, j, k, r;
    for (j = 0; j < {n}; ++j) {{
        if ({p}_REV[j]) {{
            {a} d[3];
            for (r = 0; r < 3; ++r) d[r] = x[r] - f->org[j][r];
            {p}_cross(f->om[j], d, U[j]);
        }} else {{
            for (r = 0; r < 3; ++r) U[j][r] = f->om[j][r];
        }}
    }}
    if (dq) {{
        for (j = 0; j < {n}; ++j) {{
            const {a} dj = dq[{p}_ORDER[j]];
            const int a = {p}_PAR[j];
            for (r = 0; r < 3; ++r) {{
                V[j][r] = dj * U[j][r];
                anc[j][r] = a >= 0 ? anc[a][r] + V[a][r] : 0;  /* Σ over strict ancestors */
            }}
        }}
        for (j = 0; j < {n}; ++j) {{
            {a} w[3];
            const {a} dj = dq[{p}_ORDER[j]];
            for (r = 0; r < 3; ++r) w[r] = V[j][r] + 2 * anc[j][r];
            if ({p}_REV[j]) {{
                {p}_cross(f->om[j], w, T[j]);
                for (r = 0; r < 3; ++r) T[j][r] *= dj;
            }} else {{
                T[j][0] = T[j][1] = T[j][2] = 0;
            }}
        }}
    }}
    for (i = 0; i < {nl}; ++i) {{
        const {a} *R = f->lr[i];
        const {a} *M = {p}_MASK + {n} * i;
        {a} dx[3], pl[3], gp[3], gw[3], pd[3], hp[9], cn = 0, y;
        for (r = 0; r < 3; ++r) dx[r] = x[r] - f->lt[i][r];
        for (r = 0; r < 3; ++r) pl[r] = R[r] * dx[0] + R[3 + r] * dx[1] + R[6 + r] * dx[2];
        if (dq) {{
            {a} pw[3] = {{0, 0, 0}};
            for (j = 0; j < {n}; ++j)
                for (r = 0; r < 3; ++r) pw[r] -= M[j] * V[j][r];
            for (r = 0; r < 3; ++r) pd[r] = R[r] * pw[0] + R[3 + r] * pw[1] + R[6 + r] * pw[2];
        }}
        y = hess ? {p}_net1({p}_NETS[i], pl, 0, gp, 0, hp) : {kcall};
        if ({p}_BASE_ON[i]) {{
            const {a} *bc = {p}_BASE + 5 * i;
            {a} d[3], sb, ub[3];
            for (r = 0; r < 3; ++r) d[r] = pl[r] - bc[r];
            sb = {sq}(d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + bc[3] * bc[3]);
            y += sb - bc[4];
            for (r = 0; r < 3; ++r) ub[r] = d[r] / sb;
            if (grad || curv || hess) for (r = 0; r < 3; ++r) gp[r] += ub[r];
            if (dq) {{
                const {a} up = ub[0] * pd[0] + ub[1] * pd[1] + ub[2] * pd[2];
                cn += (pd[0] * pd[0] + pd[1] * pd[1] + pd[2] * pd[2] - up * up) / sb;
            }}
            if (hess)
                for (r = 0; r < 3; ++r)
                    for (k = 0; k < 3; ++k) hp[3 * r + k] += ((r == k) - ub[r] * ub[k]) / sb;
        }}
        val[i] = y;
        if (!(grad || curv || hess)) continue;
        for (r = 0; r < 3; ++r)
            gw[r] = R[3 * r] * gp[0] + R[3 * r + 1] * gp[1] + R[3 * r + 2] * gp[2];
        if (grad)
            for (j = 0; j < {n}; ++j)
                grad[{n} * i + {p}_ORDER[j]] = -M[j] * (gw[0] * U[j][0] + gw[1] * U[j][1]
                                                        + gw[2] * U[j][2]);
        if (curv) {{
            {a} s = 0;
            for (j = 0; j < {n}; ++j)
                s += M[j] * (gw[0] * T[j][0] + gw[1] * T[j][1] + gw[2] * T[j][2]);
            curv[i] = cn + s;
        }}
        if (hess) {{
            {a} jp[{n}][3], hj[3], gxo[3];
            {t} *H = hess + {n} * {n} * i;
            for (j = 0; j < {n}; ++j)
                for (r = 0; r < 3; ++r)
                    jp[j][r] = -M[j] * (R[r] * U[j][0] + R[3 + r] * U[j][1] + R[6 + r] * U[j][2]);
            for (j = 0; j < {n}; ++j) {{
                const int qj = {p}_ORDER[j];
                for (r = 0; r < 3; ++r)
                    hj[r] = hp[3 * r] * jp[j][0] + hp[3 * r + 1] * jp[j][1]
                            + hp[3 * r + 2] * jp[j][2];
                {p}_cross(gw, f->om[j], gxo);
                for (k = 0; k <= j; ++k) {{
                    const int qk = {p}_ORDER[k];
                    {a} h = hj[0] * jp[k][0] + hj[1] * jp[k][1] + hj[2] * jp[k][2];
                    if ({p}_REV[j])  /* j is the later joint (FK order): gw·(ω_j × U_k) */
                        h += M[j] * M[k] * (gxo[0] * U[k][0] + gxo[1] * U[k][1] + gxo[2] * U[k][2]);
                    H[{n} * qj + qk] = h;
                    H[{n} * qk + qj] = h;
                }}
            }}
        }}
    }}
}}

static void {p}_eval(const {t} *q, const {t} *dq, size_t k, const {t} *x, {t} *val, {t} *grad,
                     {t} *curv, {t} *hess)
{{
    {p}_fk_t f;
    size_t i;
    {p}_fk(q, &f);
    for (i = 0; i < k; ++i)
        {p}_point(&f, dq, x + 3 * i, val + {nl} * i, grad ? grad + {nl} * {n} * i : 0,
                  curv ? curv + {nl} * i : 0, hess ? hess + {nl} * {n} * {n} * i : 0);
}}
""" + _jsdf_entry_points(ctx, f"{p}_eval")
    size = 8  # scratch arithmetic is double in both variants
    stack = (size * (3 * (sumw + 1) + 6 * maxw + 3 * maxw * maxin + 40 * n + 40 * nl + 64)
             + max(_kernel_stack(shp) for shp in shapes))
    widths = sorted({"-".join(map(str, net.widths)) for net in model.nets})
    return _Parts(f"structured: {nl} link networks {', '.join(widths)} + closed-form FK",
                  _jsdf_decls(ctx), f"#define {p}_N_LINKS {nl}\n", body, stack, nl)


def _gen_jsdf_monolithic(model: Any, ctx: _Ctx) -> _Parts:
    net: MLPWeights = model.net
    p, t, a = ctx.prefix, ctx.t, ctx.a
    n, nl = model.n_joints, model.n_links
    pairs = [(j, k) for j in range(n) for k in range(j, n)]
    rows_h = 1 + n + len(pairs)
    maxw, sumw, maxin = _net_sizes([net])
    body = _source_prelude(ctx, maxw, sumw, maxin, max(rows_h, n + 3), with_fwd=True)
    body += _net_block(ctx, f"{p}_NET", net)
    # Hessian rows: first-order rows 1 + j (∂e/∂qⱼ); second-order row for (j, k), j ≤ k
    body += _int_array(f"{p}_PJ", [1 + j for j, _ in pairs])
    body += _int_array(f"{p}_PK", [1 + k for _, k in pairs])
    ne = 2 * n + 3
    body += f"""
static const int {p}_DJ[1] = {{{n + 1}}};

/* e = [sin q, cos q, x]: rows [e, ∂e/∂qⱼ (n rows), …]; directional: + ė = [cos q ⊙ q̇,
   −sin q ⊙ q̇, 0] and ë = [−sin q ⊙ q̇², −cos q ⊙ q̇², 0] (its second-order row along ė);
   Hessian: + ∂²e/∂qⱼ∂qₖ = δⱼₖ [−sin qⱼ, −cos qⱼ] per pair j ≤ k. */
static void {p}_eval1(const {t} *q, const {t} *dq, const {t} *x, {t} *val, {t} *grad,
                      {t} *curv, {t} *hess)
{{
    {a} rows[{p}_FWD_ROWS * {ne}], out[{p}_FWD_ROWS * {nl}], s[{n}], c[{n}];
    int j, k, l, r_rows;
    for (j = 0; j < {n}; ++j) {{ s[j] = {p}_SIN(q[j]); c[j] = {p}_COS(q[j]); }}
    r_rows = hess ? {rows_h} : dq ? {n + 3} : (grad ? {n + 1} : 1);
    for (j = 0; j < r_rows * {ne}; ++j) rows[j] = 0;
    for (j = 0; j < {n}; ++j) {{ rows[j] = s[j]; rows[{n} + j] = c[j]; }}
    for (j = 0; j < 3; ++j) rows[{2 * n} + j] = x[j];
    if (r_rows > 1)
        for (j = 0; j < {n}; ++j) {{
            rows[(1 + j) * {ne} + j] = c[j];
            rows[(1 + j) * {ne} + {n} + j] = -s[j];
        }}
    if (hess) {{
        for (k = 0; k < {len(pairs)}; ++k)
            if ({p}_PJ[k] == {p}_PK[k]) {{
                j = {p}_PJ[k] - 1;
                rows[({n + 1} + k) * {ne} + j] = -s[j];
                rows[({n + 1} + k) * {ne} + {n} + j] = -c[j];
            }}
        {p}_fwd(&{p}_NET, r_rows, {n}, {p}_PJ, {p}_PK, rows, out);
    }} else if (dq) {{
        for (j = 0; j < {n}; ++j) {{
            const {a} d = dq[j];
            rows[{n + 1} * {ne} + j] = c[j] * d;
            rows[{n + 1} * {ne} + {n} + j] = -s[j] * d;
            rows[{n + 2} * {ne} + j] = -s[j] * d * d;
            rows[{n + 2} * {ne} + {n} + j] = -c[j] * d * d;
        }}
        {p}_fwd(&{p}_NET, r_rows, {n + 1}, {p}_DJ, {p}_DJ, rows, out);
    }} else {{
        {p}_fwd(&{p}_NET, r_rows, r_rows - 1, 0, 0, rows, out);
    }}
    for (l = 0; l < {nl}; ++l) {{
        val[l] = out[l];
        if (grad) for (j = 0; j < {n}; ++j) grad[{n} * l + j] = out[(1 + j) * {nl} + l];
        if (curv) curv[l] = out[{n + 2} * {nl} + l];
        if (hess)
            for (k = 0; k < {len(pairs)}; ++k) {{
                const int a = {p}_PJ[k] - 1, b = {p}_PK[k] - 1;
                const {a} h = out[({n + 1} + k) * {nl} + l];
                hess[{n * n} * l + {n} * a + b] = h;
                hess[{n * n} * l + {n} * b + a] = h;
            }}
    }}
}}

static void {p}_eval(const {t} *q, const {t} *dq, size_t k, const {t} *x, {t} *val, {t} *grad,
                     {t} *curv, {t} *hess)
{{
    size_t i;
    for (i = 0; i < k; ++i)
        {p}_eval1(q, dq, x + 3 * i, val + {nl} * i, grad ? grad + {nl} * {n} * i : 0,
                  curv ? curv + {nl} * i : 0, hess ? hess + {nl} * {n} * {n} * i : 0);
}}
""" + _jsdf_entry_points(ctx, f"{p}_eval")
    size = 8  # scratch arithmetic is double in both variants
    fr = max(rows_h, n + 3)
    stack = size * (2 * fr * maxw + fr * (ne + nl) + 2 * n + 16)
    return _Parts(f"monolithic Tanh MLP {'-'.join(map(str, net.widths))} on [sin q, cos q, x]",
                  _jsdf_decls(ctx), f"#define {p}_N_LINKS {nl}\n", body, stack, nl)


def _gen_sca_pairwise(model: Any, ctx: _Ctx) -> _Parts:
    return gen_sca_pairwise(model, ctx)


#: form key → generator(model, ctx) (see the module docstring)
GENERATORS: dict[str, Callable[[Any, _Ctx], _Parts]] = {
    "sca_mlp": _gen_sca_mlp,
    "sca_svm": _gen_sca_svm,
    "sca_pairwise": _gen_sca_pairwise,
    "jsdf_structured": _gen_jsdf_structured,
    "jsdf_monolithic": _gen_jsdf_monolithic,
}


def form_key(model: Any) -> str:
    """The :data:`GENERATORS` key of a loaded evaluator (``sca_mlp``, ``sca_svm``, …), from
    the registry of model forms (:mod:`boundary_learn.export.kinds`); ``<kind>_<form>`` for a
    form without a generator (refused where it is looked up)."""
    from boundary_learn.export.kinds import model_form
    from boundary_learn.export.modelfile import ModelFileError

    kind, form = getattr(model, "kind", ""), getattr(model, "form", "") or ""
    try:
        key = model_form({"kind": kind, "form": form}).c_key(form)
    except ModelFileError:
        key = None
    return key or f"{kind}_{form}"


def load_any(path: str | Path, *, check_limits: str = "warn") -> Any:
    """The numpy evaluator of any model file (SCA, SVM SCA, JSDF), or of a bundled model by
    name (:mod:`boundary_learn.models`)."""
    from boundary_learn.export.evaluators import load_model

    return load_model(path, check_limits=check_limits)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def generate(model: Any, *, prefix: str | None = None, float_type: str = "double",
             model_sha256: str | None = None) -> GeneratedCode:
    """C header and source for a loaded evaluator (or a model file path).

    Args:
        model: a numpy evaluator (``load_model`` / ``load_svm``) or a model file path.
        prefix: C symbol prefix (default: the file stem, sanitised).
        float_type: ``"double"`` (default) or ``"float"`` scalars and weights.
        model_sha256: SHA-256 of the model file (default: hashed from ``model.path``).

    Raises:
        ConfigError: unknown ``float_type`` or a prefix that is no C identifier.
        CodegenError: a form without a generator.
    """
    if float_type not in FLOAT_TYPES:
        raise ConfigError(f"--float must be one of {', '.join(FLOAT_TYPES)}, got {float_type!r}")
    if isinstance(model, str | Path):
        model = load_any(model)
    if model_sha256 is None:
        if model.path is None:
            raise CodegenError("model has no file: pass model_sha256")
        model_sha256 = file_sha256(model.path)
    if prefix is None:
        stem = Path(str(model.path)).stem if model.path is not None else "model"
        prefix = sanitize_prefix(stem)
    _check_prefix(prefix)
    key = form_key(model)
    gen = GENERATORS.get(key)
    if gen is None:
        raise CodegenError(f"no C generator for model form {key!r} (known: "
                           f"{', '.join(GENERATORS)})")
    ctx = _Ctx(prefix, float_type == "float")
    parts = gen(model, ctx)
    comment, defines = _identity_lines(model, model_sha256, ctx, parts.form_desc)
    extra = parts.extra_defines + f"#define {prefix}_STACK_BYTES {parts.stack_bytes}\n"
    header = _header(ctx, comment, defines, parts.decls, extra)
    source = (comment + "\n" + parts.body + "\n" + _identity_source(model, ctx))
    return GeneratedCode(prefix, header, source, str(model.kind), key, float_type, model_sha256,
                         model.n_joints, parts.n_links, parts.stack_bytes)

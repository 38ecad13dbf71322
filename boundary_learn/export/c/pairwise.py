"""C generator of the pairwise SCA form (``sca_pairwise``; :mod:`boundary_learn.export.pairwise`).

Γ(q) = smin_τ(ĥ_p(f_p(q)) − ε_p) over the checked pairs p, f_p the top 3×4 block of
T_ab = T_a⁻¹T_b (row-major), each head ĥ_p a Tanh MLP on f_p exactly as the numpy evaluator feeds
it (the raw features, no input normalisation: the model file stores none), the smooth minimum the
stable log-sum-exp of :func:`~boundary_learn.export.pairwise.smooth_min`.

Kinematics (double in both scalar variants, like the structured JSDF's): the *frames* are the
moving joints (revolute / prismatic with a q coordinate or a mimic source) above any pair link, in
tree order, fixed and locked joints folded into constants (``pre`` = parent frame → joint frame
before its motion, as :class:`~boundary_learn.export.jsdf.StructuredJSDF`'s kernel does); a pair
link's pose is its nearest frame's pose times a constant. Along q̇ the poses' first and second
time derivatives are propagated with them (Ṫ = Ṫ_p L + T_p L̇, T̈ = T̈_p L + 2Ṫ_p L̇ + T_p L̈), so
ḟ and f̈ = q̇ᵀ∇²f q̇ come from the product rule on T_ab = R_aᵀ[R_b | p_b − p_a]: second-order
forward mode, no Hessian formed.

q-derivatives of a head with feature gradient G (3×4) go through the joints' world twists
X_j = (ω_j, v_j) (revolute ω = R_j a_j, v = p_j × ω; prismatic ω = 0, v = R_j a_j):
∂T_ab/∂θ_j = s_j T_a⁻¹ X_j T_b (s_j = −1 for the joints above a only, +1 above b only; joints
above both drop out exactly), so ∂ĥ/∂θ_j = s_j⟨M, X_j⟩ = s_j(ω_j·τ + v_j·F) with
M = T_a⁻ᵀ G T_bᵀ, i.e. M₃₃ = R_a(G_R R_bᵀ + g_t p_bᵀ), F = R_a g_t and τ the axial vector of
M₃₃'s antisymmetric part. Hessian: ∂²T_ab/∂θ_i∂θ_j = T_a⁻¹ Z_ij T_b with Z = X_e X_l (both above
b, e the joint nearer the root), X_l X_e (both above a) and −X_i X_j (i above a, j above b), and
⟨M, X_x X_y⟩ = ω_yᵀM₃₃ω_x − (ω_x·ω_y) tr M₃₃ + F·(ω_x × v_y); ∇²ĥ = Jᵀ∇²_f ĥ J + that term.
The aggregate: ∇Γ = Σ w_p ∇ĥ_p, q̇ᵀ∇²Γq̇ = Σ w_p c_p − (Σ w_p ḣ_p² − Γ̇²)/τ and
∇²Γ = Σ w_p ∇²ĥ_p − (Σ w_p ∇ĥ_p∇ĥ_pᵀ − ∇Γ∇Γᵀ)/τ (softmin weights w).

The float variant (weights in single precision, arithmetic in double) feeds each head
x = f − μ_p with b₀ ← b₀ + W₀μ_p (computed in double, then rounded), μ_p the pair's features at
the centre of the trained joint range: the same function, but a first layer with an input
normalisation folded into it — the shipped UR5 heads have first-layer weights up to 660 and
biases up to 316 that cancel (features constant over the range, e.g. rotation entries of pairs
on parallel axes) — no longer loses that factor of its float precision (UR5: 3.6e-6 → 7e-8 m
head error). The double variant uses the model file's weights unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from boundary_learn.export.c.common import (
    CodegenError,
    _array,
    _comment,
    _cstr,
    _Ctx,
    _dlit,
    _int_array,
    _net_block,
    _net_sizes,
    _Parts,
    _sca_batch,
    _sca_decls,
    _source_prelude,
)
from boundary_learn.export.tanh_core import MLPWeights
from boundary_learn.robot.kinematics import FIXED, PRISMATIC, REVOLUTE, anchor_frames

__all__ = ["gen_sca_pairwise"]


def _tables(model: Any) -> dict[str, Any]:
    """Frames, pair-link slots and per-pair joint lists of a pairwise model (see the docstring)."""
    tree = model.tree
    kin = model.kin
    nl = tree.n_links
    moving = [bool(tree.joint_type[i] != FIXED
                   and (tree.q_index[i] >= 0 or tree.mimic_index[i] >= 0)) for i in range(nl)]
    for i in range(nl):
        if moving[i] and tree.joint_type[i] not in (REVOLUTE, PRISMATIC):
            raise CodegenError(f"pairwise SCA: joint of link {tree.link_names[i]!r} is neither "
                               "revolute nor prismatic")
    needed: set[int] = set()
    for a, b in kin.pairs:
        for li in (a, b):
            while li >= 0:
                needed.add(li)
                li = int(tree.parent[li])
    frames = [i for i in range(nl) if moving[i] and i in needed]
    fpos = {li: k for k, li in enumerate(frames)}
    k1, k2 = tree.motion_basis[:2]
    try:  # links no pair depends on (fixed, locked, or moving elsewhere) at their offsets
        anchor, const, pre, par = anchor_frames(tree, fpos, len(frames))
    except ValueError as e:
        raise CodegenError(str(e)) from None
    fl = np.asarray(frames, dtype=np.int64)
    basis = np.stack([pre, pre @ k1[fl], pre @ k2[fl]], axis=1)[:, :, :3, :] if frames else \
        np.zeros((0, 3, 3, 4))
    slots: list[int] = []
    for a, b in kin.pairs:
        for li in (a, b):
            if li not in slots:
                slots.append(li)
    pj, ps, poff, pna = [], [], [0], []
    for k in range(kin.n_pairs):
        ja = [int(j) for j, m in zip(kin.ja[k], kin.ma[k], strict=True) if m > 0]
        jb = [int(j) for j, m in zip(kin.jb[k], kin.mb[k], strict=True) if m > 0]
        pj += [fpos[j] for j in ja + jb]
        ps += [-1.0] * len(ja) + [1.0] * len(jb)
        pna.append(len(ja))
        poff.append(len(pj))
    return {
        "frames": frames, "par": par, "basis": basis,
        "rev": [int(tree.joint_type[i] == REVOLUTE) for i in frames],
        "offset": [float(tree.offset[i]) for i in frames],
        "axis": np.asarray(tree.axis)[fl] if frames else np.zeros((0, 3)),
        "q1": [int(tree.q_index[i]) for i in frames],
        "q2": [int(tree.mimic_index[i]) for i in frames],
        "mul": [float(tree.mimic_multiplier[i]) if tree.mimic_index[i] >= 0 else 0.0
                for i in frames],
        "slots": slots, "slot_anchor": [int(anchor[li]) for li in slots],
        "slot_const": np.stack([const[li][:3, :] for li in slots]),
        "pa": [slots.index(a) for a, _ in kin.pairs], "pb": [slots.index(b) for _, b in kin.pairs],
        "pj": pj, "ps": ps, "poff": poff, "pna": pna,
        "njmax": max([poff[k + 1] - poff[k] for k in range(kin.n_pairs)] + [1]),
    }


def _pair_comment(model: Any, ctx: _Ctx) -> str:
    """The pair table (names, certified per-pair margins) as a header comment block."""
    rows = [f" *   {k:2d}  {a:<22} {b:<22} {float(e):.9g}"
            for k, ((a, b), e) in enumerate(zip(model.pair_links, model.pair_margin,
                                                strict=True))]
    lines = [
        " * pairwise SCA form: Γ = smooth minimum (log-sum-exp, temperature τ) over the pairs of",
        " * (head distance ĥ_p − certified pair margin ε_p), metres;",
        " * Γ ≤ min_p(ĥ_p − ε_p) ≤ Γ + τ log P.",
        f" * τ = {model.tau!r} m, P = {model.n_pairs}, τ log P = "
        f"{model.smooth_min_gap_bound:.6g} m",
        " *    k  link a                 link b                 ε_p (m)",
        *rows,
    ]
    p = ctx.prefix
    return (f"/* {p}: the pairs ({p}_pair_link_a, {p}_pair_link_b, {p}_pair_margin)\n"
            + "\n".join(_comment(x) for x in lines) + "\n */")


def _block(m: int) -> int:
    """Output block of a layer's loops: the whole layer up to 64 wide (GCC then keeps the value
    and tangent accumulators in vector registers; narrower blocks defeat its vectoriser), else
    blocks of 64 where they divide it."""
    return 64 if m > 64 and m % 64 == 0 else m


def _head_kernel(widths: list[int]) -> str:
    """``@P@_head``: one head (every head has these widths) at x — value; ∇ₓy into g (if g); along
    xd (needs g) the curvature ẋᵀ∇²yẋ = Σ_k Σ_o −2 a_k μ_k ż_k² (adjoint form, μ_k = ∂y/∂z_k:
    two forward rows, value and tangent, instead of three). Sizes are compile-time constants and
    each layer's affine map is blocked over its outputs (:func:`_block`): 2.7× faster than the
    shared runtime-sized core's ``net1`` on the Panda's 12-64-64-1 heads."""
    hid = widths[1:-1]
    n_in = widths[0]
    out = [f"/* One head {'-'.join(map(str, widths))} at x (see the generator's docstring). */",
           "static @A@ @P@_head(const @P@_net *net, const @A@ *x, const @A@ *xd, @A@ *g, "
           "@A@ *curv)", "{"]
    for k, m in enumerate(hid):
        out.append(f"    @A@ a{k}[{m}], s{k}[{m}], zd{k}[{m}];")
    out += ["    const int tg = xd != 0;", "    int i, o, ob;", "    @A@ y;"]
    for k, m in enumerate(hid):
        mi = n_in if k == 0 else hid[k - 1]
        ain = "x" if k == 0 else f"a{k - 1}"
        blk = _block(m)
        out.append(f"    {{  /* layer {k}: z = W a + b, ż = W ȧ; a = tanh z */")
        out.append(f"        const @W@ *w = net->wt[{k}], *b = net->b[{k}];")
        if k == 0:
            out.append("        const @A@ *din = xd;")
        else:
            out.append(f"        @A@ din[{mi}];")
            out.append(f"        if (tg) for (i = 0; i < {mi}; ++i) "
                       f"din[i] = s{k - 1}[i] * zd{k - 1}[i];")
        out += [
            f"        for (ob = 0; ob < {m}; ob += {blk}) {{",
            f"            @A@ za[{blk}], zb[{blk}];",
            f"            for (o = 0; o < {blk}; ++o) {{ za[o] = b[ob + o]; zb[o] = 0; }}",
            "            if (tg) {",
            f"                for (i = 0; i < {mi}; ++i) {{",
            f"                    const @W@ *row = w + i * {m} + ob;",
            f"                    const @A@ ai = {ain}[i], di = din[i];",
            f"                    for (o = 0; o < {blk}; ++o) {{ za[o] += ai * row[o]; "
            "zb[o] += di * row[o]; }",
            "                }",
            "            } else {",
            f"                for (i = 0; i < {mi}; ++i) {{",
            f"                    const @W@ *row = w + i * {m} + ob;",
            f"                    const @A@ ai = {ain}[i];",
            f"                    for (o = 0; o < {blk}; ++o) za[o] += ai * row[o];",
            "                }",
            "            }",
            f"            for (o = 0; o < {blk}; ++o) {{ a{k}[ob + o] = za[o]; "
            f"zd{k}[ob + o] = zb[o]; }}",
            "        }",
            f"        for (o = 0; o < {m}; ++o) a{k}[o] = @P@_TANH(a{k}[o]);",
            f"        for (o = 0; o < {m}; ++o) s{k}[o] = 1 - a{k}[o] * a{k}[o];",
            "    }",
        ]
    nl = len(hid)
    last = f"a{nl - 1}" if nl else "x"
    ml = hid[-1] if nl else n_in
    out += [
        "    {",
        f"        const @W@ *wo = net->wt[{nl}];",
        "        @A@ s = 0;",
        f"        for (i = 0; i < {ml}; ++i) s += wo[i] * {last}[i];",
        f"        y = net->b[{nl}][0] + s;",
        "    }",
        "    if (!g) return y;",
        "    {  /* reverse pass: μ_k = g_k ⊙ s_k, g_(k−1) = W_kᵀ μ_k from g = w_o */",
        "        @A@ c = 0;",
    ]
    if nl == 0:
        out += [f"        for (i = 0; i < {n_in}; ++i) g[i] = net->wt[0][i];",
                "        if (tg) *curv = 0;", "    }", "    return y;", "}"]
        return "\n".join(out) + "\n"
    # g_L = w_o (the output weights), then layer by layer down to g = ∇ₓy
    for k in range(nl - 1, -1, -1):
        m = hid[k]
        mi = n_in if k == 0 else hid[k - 1]
        gsrc = f"net->wt[{nl}]" if k == nl - 1 else f"g{k + 1}"
        gdst = "g" if k == 0 else f"g{k}"
        out += [
            "        {",
            f"            const @W@ *w = net->wt[{k}];",
            f"            @A@ mu[{m}];",
        ]
        if k != 0:
            out.append(f"            @A@ *gd = {gdst};")
        else:
            out.append("            @A@ *gd = g;")
        out += [
            f"            for (o = 0; o < {m}; ++o) mu[o] = {gsrc}[o] * s{k}[o];",
            f"            if (tg) for (o = 0; o < {m}; ++o) "
            f"c -= 2 * a{k}[o] * mu[o] * zd{k}[o] * zd{k}[o];",
            f"            for (i = 0; i < {mi}; ++i) {{",
            f"                const @W@ *row = w + i * {m};",
            "                @A@ t = 0;",
            f"                for (o = 0; o < {m}; ++o) t += row[o] * mu[o];",
            "                gd[i] = t;",
            "            }",
            "        }",
        ]
    out += ["        if (tg) *curv = c;", "    }", "    return y;", "}"]
    # declare the intermediate adjoints g1 .. g_(L−1) at the top of the reverse block
    decl = [f"        @A@ g{k}[{hid[k - 1]}];" for k in range(1, nl)]
    i_c = out.index("        @A@ c = 0;")
    out[i_c + 1:i_c + 1] = decl
    return "\n".join(x for x in out if x != "") + "\n"


def _recentred(model: Any, heads: list[MLPWeights]) -> tuple[list[MLPWeights], np.ndarray]:
    """Single-precision weights: the heads' inputs re-centred at the features μ of the range's
    centre configuration (x = f − μ, b₀ ← b₀ + W₀μ in double, then rounded), so a first layer
    with an input normalisation folded in (large weights and biases that cancel, e.g. for a
    feature that is constant over the range) keeps its precision. Returns (heads, μ (P, 12))."""
    qc = (np.asarray(model.q_low) + np.asarray(model.q_high)) / 2
    mu = model.kin.features(qc[None])[0]  # (P, 12)
    return [MLPWeights(h.weights, (h.biases[0] + h.weights[0] @ mu[k], *h.biases[1:]))
            for k, h in enumerate(heads)], mu


def gen_sca_pairwise(model: Any, ctx: _Ctx) -> _Parts:
    """The ``sca_pairwise`` generator (registered in :data:`~.generator.GENERATORS`)."""
    p, t, a = ctx.prefix, ctx.t, ctx.a
    n, npairs = model.n_joints, model.n_pairs
    tb = _tables(model)
    nf, ns, njm = len(tb["frames"]), len(tb["slots"]), tb["njmax"]
    nf1, ns1 = max(nf, 1), max(ns, 1)
    heads: list[MLPWeights] = list(model.heads)
    center = ""
    if ctx.single:
        heads, mu = _recentred(model, heads)
        center = "for (r = 0; r < 12; ++r) x[r] -= @P@_FMU[12 * k + r];"
    maxw, sumw, maxin = _net_sizes(heads)
    body = _source_prelude(ctx, maxw, sumw, maxin, 1, with_fwd=False)
    body += f"#define {p}_LOG log\n"  # {p}_EXP: the shared prelude
    body += f"#define {p}_NF {nf}\n#define {p}_NS {ns}\n#define {p}_NJMAX {njm}\n\n"
    for k, head in enumerate(heads):
        body += _net_block(ctx, f"{p}_NET{k}", head)
    if ctx.single:
        body += _array(a, f"{p}_FMU", mu)
    body += f"static const {p}_net *const {p}_NETS[{npairs}] = {{" + ", ".join(
        f"&{p}_NET{k}" for k in range(npairs)) + "};\n"
    # frames (moving joints, tree order)
    body += _int_array(f"{p}_FPAR", tb["par"])
    body += _int_array(f"{p}_FREV", tb["rev"])
    body += _int_array(f"{p}_FQ1", tb["q1"])
    body += _int_array(f"{p}_FQ2", tb["q2"])
    body += _array(a, f"{p}_FMUL", tb["mul"])
    body += _array(a, f"{p}_FOFF", tb["offset"])
    body += _array(a, f"{p}_FBASIS", tb["basis"])
    body += _array(a, f"{p}_FAXIS", tb["axis"])
    # pair-link slots and pairs
    body += _int_array(f"{p}_SANCH", tb["slot_anchor"])
    body += _array(a, f"{p}_SCONST", tb["slot_const"])
    body += _int_array(f"{p}_PA", tb["pa"])
    body += _int_array(f"{p}_PB", tb["pb"])
    body += _int_array(f"{p}_POFF", tb["poff"])
    body += _int_array(f"{p}_PNA", tb["pna"])
    body += _int_array(f"{p}_PJ", tb["pj"])
    body += _array(a, f"{p}_PS", tb["ps"])
    body += _array(a, f"{p}_PMARGIN", model.pair_margin)
    body += f"static const {a} {p}_TAU = {_dlit(model.tau)};\n"
    body += (f"const char *const {p}_pair_link_a[{npairs}] = {{"
             + ", ".join(_cstr(x) for x, _ in model.pair_links) + "};\n")
    body += (f"const char *const {p}_pair_link_b[{npairs}] = {{"
             + ", ".join(_cstr(x) for _, x in model.pair_links) + "};\n")
    body += (f"const double {p}_pair_margin[{npairs}] = {{"
             + ", ".join(_dlit(float(e)) for e in model.pair_margin) + "};\n")
    text = _head_kernel(model.heads[0].widths) + _C_BODY
    text = text.replace("    @CENTER@\n", f"    {center}\n" if center else "")
    for key, val in (("@W@", f"{p}_real"), ("@P@", p), ("@T@", t), ("@A@", a), ("@N@", str(n))):
        text = text.replace(key, val)
    body += text.replace("@NP@", str(npairs)).replace("@NF1@", str(nf1)).replace(
        "@NS1@", str(ns1))
    body += _sca_batch(ctx)
    size = 8  # scratch arithmetic is double in both variants
    fk = 3 * 12 * nf1 + 6 * nf1 + 3 * 12 * ns1
    net = 3 * (sumw + 1) + 6 * maxw + 3 * maxw * maxin
    stack = size * (fk + net + max(npairs * 9 + 6 * nf1 + 48,
                                   npairs * (n + n * n + 1) + 12 * 12 + njm * (12 + njm + 1)
                                   + 64) + 64)
    widths = "-".join(map(str, model.heads[0].widths))
    decls = _sca_decls(ctx) + f"""/* Per-pair head distances ĥ_p(q) (m, before the margins): value:
   {p}_N_PAIRS. */
void {p}_pair_values(const {t} *q, {t} *value);
/* The pairs (link names) and their certified margins ε_p (m), in the order of the heads. */
extern const char *const {p}_pair_link_a[{p}_N_PAIRS];
extern const char *const {p}_pair_link_b[{p}_N_PAIRS];
extern const double {p}_pair_margin[{p}_N_PAIRS];
"""
    extra = (_pair_comment(model, ctx) + "\n"
             f"#define {p}_N_PAIRS {npairs}\n"
             f"#define {p}_SMOOTH_MIN_TAU {_dlit(model.tau)}\n"
             f"#define {p}_SMOOTH_MIN_GAP_BOUND {_dlit(model.smooth_min_gap_bound)}\n")
    return _Parts(f"pairwise: {npairs} Tanh heads {widths} on relative link poses, smooth "
                  f"minimum τ = {model.tau:g} m, closed-form FK", decls, extra, body, stack)


_C_BODY = r"""
typedef struct {
    @A@ T[@NF1@][12], D[@NF1@][12], DD[@NF1@][12];  /* frame poses (3x4 rows), d/dt, d²/dt² */
    @A@ om[@NF1@][3], v[@NF1@][3];                  /* world twists of the frames' joints */
    @A@ S[@NS1@][12], SD[@NS1@][12], SDD[@NS1@][12];  /* pair-link poses, d/dt, d²/dt² */
} @P@_fk_t;

/* C (+)= s A·B on the top 3x4 blocks of 4x4 matrices; B's last row is (0 0 0 1) when baff (a
   pose), else 0 (a time derivative). */
static void @P@_mm(const @A@ *A, const @A@ *B, int baff, @A@ s, int add, @A@ *C)
{
    int r, k;
    for (r = 0; r < 3; ++r) {
        const @A@ a0 = A[4 * r], a1 = A[4 * r + 1], a2 = A[4 * r + 2];
        for (k = 0; k < 4; ++k) {
            @A@ c = a0 * B[k] + a1 * B[4 + k] + a2 * B[8 + k];
            if (baff && k == 3) c += A[4 * r + 3];
            C[4 * r + k] = add ? C[4 * r + k] + s * c : s * c;
        }
    }
}

/* C (+)= s R_Aᵀ E (R_A the rotation block of A; E 3x4). */
static void @P@_tmm(const @A@ *A, const @A@ *E, @A@ s, int add, @A@ *C)
{
    int r, k;
    for (r = 0; r < 3; ++r)
        for (k = 0; k < 4; ++k) {
            const @A@ c = A[r] * E[k] + A[4 + r] * E[4 + k] + A[8 + r] * E[8 + k];
            C[4 * r + k] = add ? C[4 * r + k] + s * c : s * c;
        }
}

/* Poses of the frames and the pair links; twists if twist; d/dt and d²/dt² along dq if dq. */
static void @P@_fk(const @T@ *q, const @T@ *dq, int twist, @P@_fk_t *f)
{
    int j, i, r;
    for (j = 0; j < @P@_NF; ++j) {
        const @A@ *bs = @P@_FBASIS + 36 * j;
        const int pj = @P@_FPAR[j];
        @A@ th = @P@_FOFF[j], thd = 0, sa, sb, cb = 0, L[12];
        if (@P@_FQ1[j] >= 0) {
            th += q[@P@_FQ1[j]];
            if (dq) thd += dq[@P@_FQ1[j]];
        }
        if (@P@_FQ2[j] >= 0) {
            th += q[@P@_FQ2[j]] * @P@_FMUL[j];
            if (dq) thd += dq[@P@_FQ2[j]] * @P@_FMUL[j];
        }
        if (@P@_FREV[j]) {
            sa = @P@_SIN(th);
            cb = @P@_COS(th);
            sb = 1 - cb;
        } else {
            sa = th;
            sb = 0;
        }
        for (r = 0; r < 12; ++r) L[r] = bs[r] + sa * bs[12 + r] + sb * bs[24 + r];
        if (pj < 0) {
            for (r = 0; r < 12; ++r) f->T[j][r] = L[r];
        } else {
            @P@_mm(f->T[pj], L, 1, 1, 0, f->T[j]);
        }
        if (twist) {
            const @A@ *R = f->T[j], *ax = @P@_FAXIS + 3 * j;
            @A@ w[3];
            for (r = 0; r < 3; ++r)
                w[r] = R[4 * r] * ax[0] + R[4 * r + 1] * ax[1] + R[4 * r + 2] * ax[2];
            if (@P@_FREV[j]) {  /* ω = R a, v = p × ω */
                const @A@ px = R[3], py = R[7], pz = R[11];
                for (r = 0; r < 3; ++r) f->om[j][r] = w[r];
                f->v[j][0] = py * w[2] - pz * w[1];
                f->v[j][1] = pz * w[0] - px * w[2];
                f->v[j][2] = px * w[1] - py * w[0];
            } else {  /* ω = 0, v = R a */
                for (r = 0; r < 3; ++r) { f->om[j][r] = 0; f->v[j][r] = w[r]; }
            }
        }
        if (dq) {
            @A@ ad, bd, add, bdd, Ld[12], Ldd[12];
            if (@P@_FREV[j]) {
                ad = cb * thd;
                bd = sa * thd;
                add = -sa * thd * thd;
                bdd = cb * thd * thd;
            } else {
                ad = thd;
                bd = add = bdd = 0;
            }
            for (r = 0; r < 12; ++r) {
                Ld[r] = ad * bs[12 + r] + bd * bs[24 + r];
                Ldd[r] = add * bs[12 + r] + bdd * bs[24 + r];
            }
            if (pj < 0) {
                for (r = 0; r < 12; ++r) { f->D[j][r] = Ld[r]; f->DD[j][r] = Ldd[r]; }
            } else {
                @P@_mm(f->D[pj], L, 1, 1, 0, f->D[j]);
                @P@_mm(f->T[pj], Ld, 0, 1, 1, f->D[j]);
                @P@_mm(f->DD[pj], L, 1, 1, 0, f->DD[j]);
                @P@_mm(f->D[pj], Ld, 0, 2, 1, f->DD[j]);
                @P@_mm(f->T[pj], Ldd, 0, 1, 1, f->DD[j]);
            }
        }
    }
    for (i = 0; i < @P@_NS; ++i) {
        const int an = @P@_SANCH[i];
        const @A@ *c = @P@_SCONST + 12 * i;
        if (an < 0) {
            for (r = 0; r < 12; ++r) { f->S[i][r] = c[r]; f->SD[i][r] = 0; f->SDD[i][r] = 0; }
            continue;
        }
        @P@_mm(f->T[an], c, 1, 1, 0, f->S[i]);
        if (dq) {
            @P@_mm(f->D[an], c, 1, 1, 0, f->SD[i]);
            @P@_mm(f->DD[an], c, 1, 1, 0, f->SDD[i]);
        }
    }
}

/* Features of pair k: x = top 3x4 of T_a⁻¹T_b = R_aᵀ[R_b | p_b − p_a] (row-major; the float
   variant subtracts the centring μ_k); with dq also ẋ and ẍ (product rule). */
static void @P@_feat(const @P@_fk_t *f, int k, int dq, @A@ *x, @A@ *xd, @A@ *xdd)
{
    const int ia = @P@_PA[k], ib = @P@_PB[k];
    const @A@ *la = f->S[ia], *lb = f->S[ib];
    @A@ e[12];
    int r;
    for (r = 0; r < 12; ++r) e[r] = lb[r];
    for (r = 0; r < 3; ++r) e[4 * r + 3] = lb[4 * r + 3] - la[4 * r + 3];
    @P@_tmm(la, e, 1, 0, x);
    @CENTER@
    if (dq) {
        const @A@ *da = f->SD[ia], *db = f->SD[ib], *dda = f->SDD[ia], *ddb = f->SDD[ib];
        @A@ ed[12], edd[12];
        for (r = 0; r < 12; ++r) { ed[r] = db[r]; edd[r] = ddb[r]; }
        for (r = 0; r < 3; ++r) {
            ed[4 * r + 3] = db[4 * r + 3] - da[4 * r + 3];
            edd[4 * r + 3] = ddb[4 * r + 3] - dda[4 * r + 3];
        }
        @P@_tmm(da, e, 1, 0, xd);
        @P@_tmm(la, ed, 1, 1, xd);
        @P@_tmm(dda, e, 1, 0, xdd);
        @P@_tmm(da, ed, 2, 1, xdd);
        @P@_tmm(la, edd, 1, 1, xdd);
    }
}

/* M₃₃ = R_a(G_R R_bᵀ + g_t p_bᵀ) (9, row-major) and F = R_a g_t of pair k for the feature
   gradient g (12): ∂ĥ/∂θ_j = s_j(ω_j·τ + v_j·F), τ the axial vector of M₃₃. */
static void @P@_pull(const @P@_fk_t *f, int k, const @A@ *g, @A@ *m33, @A@ *fv)
{
    const @A@ *la = f->S[@P@_PA[k]], *lb = f->S[@P@_PB[k]];
    @A@ nn[9];
    int r, c;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c)
            nn[3 * r + c] = g[4 * r] * lb[4 * c] + g[4 * r + 1] * lb[4 * c + 1]
                            + g[4 * r + 2] * lb[4 * c + 2] + g[4 * r + 3] * lb[4 * c + 3];
    for (r = 0; r < 3; ++r) {
        for (c = 0; c < 3; ++c)
            m33[3 * r + c] = la[4 * r] * nn[c] + la[4 * r + 1] * nn[3 + c]
                             + la[4 * r + 2] * nn[6 + c];
        fv[r] = la[4 * r] * g[3] + la[4 * r + 1] * g[7] + la[4 * r + 2] * g[11];
    }
}

static void @P@_wrench(const @P@_fk_t *f, int k, const @A@ *g, @A@ *w6)
{
    @A@ m[9];
    @P@_pull(f, k, g, m, w6 + 3);
    w6[0] = m[7] - m[5];
    w6[1] = m[2] - m[6];
    w6[2] = m[3] - m[1];
}

/* Smooth minimum of x (@NP@): Γ and the softmin weights w. */
static @A@ @P@_smin(const @A@ *x, @A@ *w)
{
    @A@ m = x[0], s = 0;
    int k;
    for (k = 1; k < @NP@; ++k) if (x[k] < m) m = x[k];
    for (k = 0; k < @NP@; ++k) { w[k] = @P@_EXP(-(x[k] - m) / @P@_TAU); s += w[k]; }
    for (k = 0; k < @NP@; ++k) w[k] /= s;
    return m - @P@_TAU * @P@_LOG(s);
}

/* Γ; ∇Γ if grad; with dq also the curvature q̇ᵀ∇²Γq̇ (if curv). */
static @A@ @P@_sca(const @T@ *q, const @T@ *dq, @T@ *grad, @T@ *curv)
{
    @P@_fk_t f;
    @A@ xs[@NP@], w[@NP@], w6[@NP@][6], yd[@NP@], ydd[@NP@], val;
    const int order = grad != 0 || dq != 0;
    int k, i, j;
    @P@_fk(q, dq, order, &f);
    for (k = 0; k < @NP@; ++k) {
        @A@ x[12], xd[12], xdd[12], g[12], c = 0, y;
        @P@_feat(&f, k, dq != 0, x, xd, xdd);
        y = @P@_head(@P@_NETS[k], x, dq ? xd : 0, order ? g : 0, &c);
        xs[k] = y - @P@_PMARGIN[k];
        if (dq) {
            @A@ s1 = 0, s2 = 0;
            for (i = 0; i < 12; ++i) { s1 += g[i] * xd[i]; s2 += g[i] * xdd[i]; }
            yd[k] = s1;
            ydd[k] = c + s2;
        }
        if (order) @P@_wrench(&f, k, g, w6[k]);
    }
    val = @P@_smin(xs, w);
    if (order) {
        @A@ acc[@NF1@][6];
        for (j = 0; j < @P@_NF; ++j) for (i = 0; i < 6; ++i) acc[j][i] = 0;
        for (k = 0; k < @NP@; ++k)
            for (i = @P@_POFF[k]; i < @P@_POFF[k + 1]; ++i) {
                const @A@ s = w[k] * @P@_PS[i];
                @A@ *ac = acc[@P@_PJ[i]];
                for (j = 0; j < 6; ++j) ac[j] += s * w6[k][j];
            }
        @A@ gq[@N@];
        for (j = 0; j < @N@; ++j) gq[j] = 0;
        for (j = 0; j < @P@_NF; ++j) {
            const @A@ gt = f.om[j][0] * acc[j][0] + f.om[j][1] * acc[j][1] + f.om[j][2] * acc[j][2]
                          + f.v[j][0] * acc[j][3] + f.v[j][1] * acc[j][4] + f.v[j][2] * acc[j][5];
            if (@P@_FQ1[j] >= 0) gq[@P@_FQ1[j]] += gt;
            if (@P@_FQ2[j] >= 0) gq[@P@_FQ2[j]] += @P@_FMUL[j] * gt;
        }
        if (grad) for (j = 0; j < @N@; ++j) grad[j] = (@T@)gq[j];
    }
    if (dq && curv) {
        @A@ gd = 0, s1 = 0, s2 = 0;
        for (k = 0; k < @NP@; ++k) {
            gd += w[k] * yd[k];
            s1 += w[k] * ydd[k];
            s2 += w[k] * yd[k] * yd[k];
        }
        *curv = (@T@)(s1 - (s2 - gd * gd) / @P@_TAU);
    }
    return val;
}

/* ⟨M, X_x X_y⟩ for the world twists of frames x, y. */
static @A@ @P@_q2(const @P@_fk_t *f, const @A@ *m33, @A@ tr, const @A@ *fv, int x, int y)
{
    const @A@ *ox = f->om[x], *oy = f->om[y], *vy = f->v[y];
    @A@ h = 0, c[3];
    int r;
    for (r = 0; r < 3; ++r)
        h += oy[r] * (m33[3 * r] * ox[0] + m33[3 * r + 1] * ox[1] + m33[3 * r + 2] * ox[2]);
    h -= tr * (ox[0] * oy[0] + ox[1] * oy[1] + ox[2] * oy[2]);
    c[0] = ox[1] * vy[2] - ox[2] * vy[1];
    c[1] = ox[2] * vy[0] - ox[0] * vy[2];
    c[2] = ox[0] * vy[1] - ox[1] * vy[0];
    return h + fv[0] * c[0] + fv[1] * c[1] + fv[2] * c[2];
}

/* Γ, ∇Γ and ∇²Γ (hess: @N@ x @N@, row-major). */
static @A@ @P@_sca_hess(const @T@ *q, @T@ *grad, @T@ *hess)
{
    @P@_fk_t f;
    @A@ xs[@NP@], w[@NP@], gp[@NP@][@N@], hp[@NP@][@N@ * @N@], val;
    int k, i, j, r, l;
    @P@_fk(q, 0, 1, &f);
    for (k = 0; k < @NP@; ++k) {
        const int off = @P@_POFF[k], nj = @P@_POFF[k + 1] - off, na = @P@_PNA[k];
        const @A@ *la = f.S[@P@_PA[k]], *lb = f.S[@P@_PB[k]];
        @A@ x[12], g[12], hf[144], m33[9], fv[3], tr, df[@P@_NJMAX][12], gth[@P@_NJMAX];
        @A@ *hk = hp[k];
        @P@_feat(&f, k, 0, x, 0, 0);
        xs[k] = @P@_net1(@P@_NETS[k], x, 0, g, 0, hf) - @P@_PMARGIN[k];
        @P@_pull(&f, k, g, m33, fv);
        tr = m33[0] + m33[4] + m33[8];
        for (i = 0; i < @N@; ++i) gp[k][i] = 0;
        for (i = 0; i < @N@ * @N@; ++i) hk[i] = 0;
        for (i = 0; i < nj; ++i) {
            const int fr = @P@_PJ[off + i];
            const @A@ s = @P@_PS[off + i], *o = f.om[fr], *v = f.v[fr];
            @A@ u[12];
            /* ∂x/∂θ = s R_aᵀ[ω × R_b | ω × p_b + v] */
            for (l = 0; l < 4; ++l) {
                const @A@ b0 = lb[l], b1 = lb[4 + l], b2 = lb[8 + l];
                u[l] = o[1] * b2 - o[2] * b1;
                u[4 + l] = o[2] * b0 - o[0] * b2;
                u[8 + l] = o[0] * b1 - o[1] * b0;
            }
            for (r = 0; r < 3; ++r) u[4 * r + 3] += v[r];
            @P@_tmm(la, u, s, 0, df[i]);
            gth[i] = s * (o[0] * (m33[7] - m33[5]) + o[1] * (m33[2] - m33[6])
                          + o[2] * (m33[3] - m33[1]) + v[0] * fv[0] + v[1] * fv[1] + v[2] * fv[2]);
        }
        for (i = 0; i < nj; ++i) {
            const int fi = @P@_PJ[off + i];
            @A@ hd[12];
            for (r = 0; r < 12; ++r) {
                @A@ s = 0;
                for (l = 0; l < 12; ++l) s += hf[12 * r + l] * df[i][l];
                hd[r] = s;
            }
            if (@P@_FQ1[fi] >= 0) gp[k][@P@_FQ1[fi]] += gth[i];
            if (@P@_FQ2[fi] >= 0) gp[k][@P@_FQ2[fi]] += @P@_FMUL[fi] * gth[i];
            for (j = 0; j <= i; ++j) {
                const int fj = @P@_PJ[off + j];
                const int bi = i >= na, bj = j >= na;
                @A@ h = 0;
                for (r = 0; r < 12; ++r) h += hd[r] * df[j][r];
                /* j < i: j is the joint nearer the root when both are on one side */
                if (bi && bj) h += @P@_q2(&f, m33, tr, fv, fj, fi);
                else if (!bi && !bj) h += @P@_q2(&f, m33, tr, fv, fi, fj);
                else if (bi) h -= @P@_q2(&f, m33, tr, fv, fj, fi);
                else h -= @P@_q2(&f, m33, tr, fv, fi, fj);
                {
                    const int ci[2] = {@P@_FQ1[fi], @P@_FQ2[fi]};
                    const int cj[2] = {@P@_FQ1[fj], @P@_FQ2[fj]};
                    const @A@ mi[2] = {1, @P@_FMUL[fi]}, mj[2] = {1, @P@_FMUL[fj]};
                    int a1, a2;
                    for (a1 = 0; a1 < 2; ++a1)
                        for (a2 = 0; a2 < 2; ++a2) {
                            if (ci[a1] < 0 || cj[a2] < 0) continue;
                            hk[@N@ * ci[a1] + cj[a2]] += mi[a1] * mj[a2] * h;
                            if (i != j) hk[@N@ * cj[a2] + ci[a1]] += mi[a1] * mj[a2] * h;
                        }
                }
            }
        }
    }
    val = @P@_smin(xs, w);
    {
        @A@ g[@N@];
        for (i = 0; i < @N@; ++i) {
            @A@ s = 0;
            for (k = 0; k < @NP@; ++k) s += w[k] * gp[k][i];
            g[i] = s;
            grad[i] = (@T@)s;
        }
        for (i = 0; i < @N@; ++i)
            for (j = 0; j <= i; ++j) {
                @A@ s = 0, o = 0, h;
                for (k = 0; k < @NP@; ++k) {
                    s += w[k] * hp[k][@N@ * i + j];
                    o += w[k] * gp[k][i] * gp[k][j];
                }
                h = s - (o - g[i] * g[j]) / @P@_TAU;
                hess[@N@ * i + j] = (@T@)h;
                hess[@N@ * j + i] = (@T@)h;
            }
    }
    return val;
}

@T@ @P@_value(const @T@ *q) { return (@T@)@P@_sca(q, 0, 0, 0); }

@T@ @P@_value_gradient(const @T@ *q, @T@ *grad) { return (@T@)@P@_sca(q, 0, grad, 0); }

@T@ @P@_value_gradient_hessian(const @T@ *q, @T@ *grad, @T@ *hess)
{ return (@T@)@P@_sca_hess(q, grad, hess); }

@T@ @P@_directional(const @T@ *q, const @T@ *dq, @T@ *grad, @T@ *curvature)
{ return (@T@)@P@_sca(q, dq, grad, curvature); }

void @P@_pair_values(const @T@ *q, @T@ *value)
{
    @P@_fk_t f;
    int k;
    @P@_fk(q, 0, 0, &f);
    for (k = 0; k < @NP@; ++k) {
        @A@ x[12];
        @P@_feat(&f, k, 0, x, 0, 0);
        value[k] = (@T@)@P@_head(@P@_NETS[k], x, 0, 0, 0);
    }
}
"""

"""Fixed-width Tanh-MLP kernels: one C function per network shape, sizes as compile-time constants.

The shared core's ``net1`` (:mod:`.core`) takes the widths at run time; the compiler then cannot
keep accumulators in registers nor unroll, and the directional call runs three forward rows
(z, ż, z̈) and a reverse pass. The kernel :func:`mlp_kernel` writes for one shape (every network
of that shape shares it; the weights come from the ``@P@_net`` descriptor) computes

* y — one forward row;
* ∇ₓy — the reverse (adjoint) pass ``μ_k = g_k ⊙ s_k``, ``g_(k−1) = W_kᵀ μ_k`` from g = w_o;
* ẋᵀ∇²yẋ along ẋ — one forward tangent row ż (``ż_1 = W_1 ẋ``, ``ż_k = W_k (s_(k−1) ⊙
  ż_(k−1))``) and the adjoint form of the curvature, ``Σ_k Σ_o −2 a_k μ_k ż_k²`` (the Hessian's
  ``Σ_k P_kᵀ diag(−2 a_k ⊙ μ_k) P_k`` contracted with ẋ twice, ``P_k ẋ = ż_k``): two forward
  rows and one reverse pass instead of three forward rows and a reverse pass.

Loops (weights Wᵀ in the blocked layout of :func:`blocked`, a second copy of a layer's weights in
the generated file where it differs from the (in, out) row-major one the Hessian core reads):

* forward: outputs in blocks of :data:`FWD_BLOCK` (value and tangent accumulators of a block stay
  in vector registers; each weight row segment is read once for both rows, the block's weights
  as one contiguous stream);
* reverse: block by block (the same stream), :data:`BWD_ROWS` rows of Wᵀ at a time against μ,
  each dot product over :data:`BWD_LANES` partial sums (independent accumulator chains).

tanh z is computed as 1 − 2 / (exp(2z) + 1), z clamped to ±40 (where tanh rounds to ±1): the
vectorised exp (libmvec under ``-ffast-math``) is about 2.7× faster than the vectorised tanh, and
the absolute error stays at the 1e-16 level (the relative error of a tiny activation is larger,
but an activation only enters sums next to O(1) terms).

The weight traffic is the bound on wide networks (panda_sca 7-256-256-128-64-1: 0.87 MB of double
weights, read once per pass from L2): the directional call costs about what value + gradient do.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["BWD_LANES", "BWD_ROWS", "FWD_BLOCK", "kernel_name", "mlp_kernel"]

#: forward-pass output block (doubles): 2 rows x 64 = 16 AVX-512 / 32 AVX2 registers' worth
FWD_BLOCK = 64
#: reverse pass: rows of Wᵀ per block, and partial sums per row
BWD_ROWS = 1
BWD_LANES = 16


def kernel_name(widths: list[int] | tuple[int, ...]) -> str:
    """``@P@_mlp_<widths joined by _>``: the kernel of networks of these widths."""
    return "@P@_mlp_" + "_".join(str(int(w)) for w in widths)


def _blocks(m: int, blk: int) -> list[tuple[int, int]]:
    """(start, width) of the output blocks of an m-wide layer: full blocks, then the rest."""
    out = [(o, blk) for o in range(0, m - m % blk, blk)]
    if m % blk:
        out.append((m - m % blk, m % blk))
    return out


def _fwd_layer(k: int, mi: int, m: int, ain: str, blk: int) -> list[str]:
    """Layer k: z = W a + b (and ż = W ȧ when tg) into a{k}, zd{k}; then a = tanh z, s = 1 − a²."""
    out = [f"    {{  /* layer {k}: {mi} -> {m} */",
           f"        const @W@ *restrict w = net->wt[{k}], *restrict b = net->b[{k}];"]
    din = "xd" if k == 0 else "din"
    if k > 0:
        out += [f"        @A@ din[{mi}];",
                f"        if (tg) for (i = 0; i < {mi}; ++i) din[i] = s{k - 1}[i] * zd{k - 1}[i];"]
    # group blocks of the same width under one loop
    groups: list[tuple[int, int, int]] = []  # (start, width, count)
    for o0, wdt in _blocks(m, blk):
        if groups and groups[-1][1] == wdt:
            s, w_, c = groups[-1]
            groups[-1] = (s, w_, c + 1)
        else:
            groups.append((o0, wdt, 1))
    for s, wdt, cnt in groups:
        end = s + wdt * cnt
        out += [
            f"        for (ob = {s}; ob < {end}; ob += {wdt}) {{",
            f"            @A@ za[{wdt}], zb[{wdt}];",
            f"            for (o = 0; o < {wdt}; ++o) za[o] = b[ob + o];",
            "            if (tg) {",
            f"                for (o = 0; o < {wdt}; ++o) zb[o] = 0;",
            f"                for (i = 0; i < {mi}; ++i) {{",
            f"                    const @W@ *restrict row = w + ob * {mi} + i * {wdt};",
            f"                    const @A@ ai = {ain}[i], di = {din}[i];",
            f"                    for (o = 0; o < {wdt}; ++o) {{ za[o] += ai * row[o]; "
            "zb[o] += di * row[o]; }",
            "                }",
            f"                for (o = 0; o < {wdt}; ++o) zd{k}[ob + o] = zb[o];",
            "            } else {",
            f"                for (i = 0; i < {mi}; ++i) {{",
            f"                    const @W@ *restrict row = w + ob * {mi} + i * {wdt};",
            f"                    const @A@ ai = {ain}[i];",
            f"                    for (o = 0; o < {wdt}; ++o) za[o] += ai * row[o];",
            "                }",
            "            }",
            f"            for (o = 0; o < {wdt}; ++o) a{k}[ob + o] = za[o];",
            "        }",
        ]
    out += [f"        for (o = 0; o < {m}; ++o) {{  /* tanh z = 1 − 2 / (exp 2z + 1) */",
            f"            const @A@ zc = a{k}[o] < -40 ? -40 : (a{k}[o] > 40 ? 40 : a{k}[o]);",
            f"            a{k}[o] = 1 - 2 / (@P@_EXP(2 * zc) + 1);",
            "        }",
            f"        if (need_s) for (o = 0; o < {m}; ++o) s{k}[o] = 1 - a{k}[o] * a{k}[o];",
            "    }"]
    return out


def _dot_rows(mi: int, m: int, src_w: str, mu: str, dst: str, blk: int, rows: int,
              lanes: int) -> list[str]:
    """dst[i] = Σ_o Wᵀ[i][o] mu[o] for i < mi over the blocked layout (:func:`blocked`): block
    by block (a contiguous stream), ``rows`` rows at a time, ``lanes`` partial sums per row."""
    out = [f"            const @W@ *restrict w = {src_w};"]
    for bi, (o0, wdt) in enumerate(_blocks(m, blk)):
        ln = min(lanes, wdt)
        full = wdt - wdt % ln
        op = "=" if bi == 0 else "+="

        def block(nr: int, start: str, o0: int = o0, wdt: int = wdt, ln: int = ln,
                  full: int = full, op: str = op) -> list[str]:
            seg = f"w + {o0 * mi} + ({start}) * {wdt}"
            b = [f"                const @W@ *restrict sg = {seg};",
                 f"                const @A@ *restrict mb = {mu} + {o0};",
                 f"                @A@ t[{nr}][{ln}];", "                int r, l;",
                 f"                for (r = 0; r < {nr}; ++r) for (l = 0; l < {ln}; ++l) "
                 "t[r][l] = 0;",
                 f"                for (o = 0; o < {full}; o += {ln})",
                 f"                    for (r = 0; r < {nr}; ++r)",
                 f"                        for (l = 0; l < {ln}; ++l)",
                 f"                            t[r][l] += sg[r * {wdt} + o + l] * mb[o + l];"]
            if full < wdt:
                b += [f"                for (o = {full}; o < {wdt}; ++o)",
                      f"                    for (r = 0; r < {nr}; ++r) "
                      f"t[r][0] += sg[r * {wdt} + o] * mb[o];"]
            b += [f"                for (r = 0; r < {nr}; ++r) {{",
                  "                    @A@ u = 0;",
                  f"                    for (l = 0; l < {ln}; ++l) u += t[r][l];",
                  f"                    {dst}[{start} + r] {op} u;",
                  "                }"]
            return b

        nr = max(1, min(rows, mi))
        nfull = mi - mi % nr
        if nfull:
            out += [f"            for (i = 0; i < {nfull}; i += {nr}) {{", *block(nr, "i"),
                    "            }"]
        if nfull < mi:
            out += ["            {", *block(mi - nfull, str(nfull)), "            }"]
    return out


def blocked(wt: Any, blk: int = FWD_BLOCK) -> Any:
    """Wᵀ (in, out) in the kernels' layout: the output blocks of :func:`_blocks` one after the
    other, each (in, block width) row-major — both passes then read the weights as one stream."""
    wt = np.asarray(wt)
    m = wt.shape[1]
    return np.concatenate([wt[:, o0:o0 + wdt].ravel() for o0, wdt in _blocks(m, blk)])


def mlp_kernel(widths: list[int] | tuple[int, ...], *, fwd_block: int = FWD_BLOCK,
               bwd_rows: int = BWD_ROWS, bwd_lanes: int = BWD_LANES) -> str:
    """C text (``@P@``/``@A@``/``@W@`` placeholders, as :data:`.core.CORE`) of
    ``@A@ <kernel_name>(const @P@_net *net, const @A@ *x, const @A@ *xd, @A@ *g, @A@ *curv)``:
    y at x; ∇ₓy into g when g is not NULL; along xd (not NULL: g must not be NULL either)
    *curv = xdᵀ∇²y xd. One output; see the module docstring."""
    widths = [int(w) for w in widths]
    if widths[-1] != 1:
        raise ValueError("mlp_kernel: one-output networks only")
    hid = widths[1:-1]
    n_in = widths[0]
    nl = len(hid)
    name = kernel_name(widths)
    out = [f"/* Tanh MLP {'-'.join(map(str, widths))}: y; ∇ₓy (g); ẋᵀ∇²yẋ (curv, along xd) "
           "(boundary_learn.export.c.mlpkernel). */",
           f"static @A@ {name}(const @P@_net *net, const @A@ *restrict x, const @A@ *restrict xd,",
           "                    @A@ *restrict g, @A@ *restrict curv)", "{"]
    for k, m in enumerate(hid):
        out.append(f"    @A@ a{k}[{m}], s{k}[{m}], zd{k}[{m}];")
    out += ["    const int tg = xd != 0, need_s = g != 0 || tg;", "    int i, o, ob;", "    @A@ y;",
            "    (void)ob;"]
    for k, m in enumerate(hid):
        mi = n_in if k == 0 else hid[k - 1]
        out += _fwd_layer(k, mi, m, "x" if k == 0 else f"a{k - 1}", fwd_block)
    last = f"a{nl - 1}" if nl else "x"
    ml = hid[-1] if nl else n_in
    out += ["    {",
            f"        const @W@ *restrict wo = net->wt[{nl}];",
            "        @A@ u = 0;",
            f"        for (i = 0; i < {ml}; ++i) u += wo[i] * {last}[i];",
            f"        y = net->b[{nl}][0] + u;",
            "    }",
            "    if (!g) return y;"]
    if nl == 0:
        out += [f"    for (i = 0; i < {n_in}; ++i) g[i] = net->wt[0][i];",
                "    if (tg) *curv = 0;", "    return y;", "}"]
        return "\n".join(out) + "\n"
    out += ["    {  /* reverse pass: μ_k = g_k ⊙ s_k, g_(k−1) = W_kᵀ μ_k from g_L = w_o */",
            "        @A@ c = 0;"]
    out += [f"        @A@ g{k}[{hid[k - 1]}];" for k in range(1, nl)]
    for k in range(nl - 1, -1, -1):
        m = hid[k]
        mi = n_in if k == 0 else hid[k - 1]
        gsrc = f"net->wt[{nl}]" if k == nl - 1 else f"g{k + 1}"
        gdst = "g" if k == 0 else f"g{k}"
        out += ["        {",
                f"            @A@ mu[{m}];",
                f"            for (o = 0; o < {m}; ++o) mu[o] = {gsrc}[o] * s{k}[o];",
                f"            if (tg) for (o = 0; o < {m}; ++o) "
                f"c -= 2 * a{k}[o] * mu[o] * zd{k}[o] * zd{k}[o];"]
        out += ["            {", *_dot_rows(mi, m, f"net->wt[{k}]", "mu", gdst, fwd_block,
                                            bwd_rows, bwd_lanes), "            }"]
        out.append("        }")
    out += ["        if (tg) *curv = c;", "    }", "    return y;", "}"]
    return "\n".join(out) + "\n"

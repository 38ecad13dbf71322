"""C99 text of the Tanh-MLP derivative core shared by every generated evaluator.

The same math as :mod:`boundary_learn.export.tanh_core`, written out for a C compiler. ``@P@`` is
replaced by the model's prefix (every symbol of a generated file carries it, so several models
link into one program, even in one unity-build translation unit), ``@W@`` by the weights' type
``@P@_real`` (float or double) and ``@A@`` by the arithmetic type ``@P@_acc`` (always double:
the float variant stores weights in single precision and accumulates in double).

Network (``dims[0]`` inputs, ``n_layers`` affine layers, the last one linear):
``z_k = W_k a_{k-1} + b_k``, ``a_k = tanh z_k`` (hidden), ``y = W_o a_L + b_o``;
weights stored transposed, Wᵀ (in, out) row-major (the model file's values, exactly), so the
forward layers are vectorisable axpy loops over the outputs and the reverse pass dot products.

Routines (static, no allocation: every scratch array lives on the stack, sized by the model's
widest layer ``@P@_MAXW``):

* ``net1``: one-output network at one input x — value; gradient by one reverse (adjoint) pass,
  ``g_{k-1} = (g_k ⊙ s_k) W_k`` from ``g = w_o`` (s = 1 − a²); the curvature ẋᵀ∇²y ẋ by
  second-order forward mode along ẋ (rows z, ż, z̈ per layer: ż = W ȧ, z̈ = W ä,
  ȧ = s ż, ä = s (z̈ − 2 a ż²); ÿ = w_o · ä_L); the Hessian by the adjoint form
  ``∇²y = Σ_k P_kᵀ diag(−2 a_k ⊙ μ_k) P_k`` with ``P_k = ∂z_k/∂x`` (``P_1 = W_1``,
  ``P_k = W_k diag(s_{k−1}) P_{k−1}``) and ``μ_k = ∂y/∂z_k = g_k ⊙ s_k``.
* ``fwd``: a multi-output network on R stacked input rows in second-order forward mode: row 0 the
  input, rows 1 … nf first-order tangents, rows nf + 1 … R − 1 second-order tangents, each the
  second derivative along a pair (j, k) of first-order rows with its own input term:
  ``ä_jk = s ⊙ (W ä_jk) − 2 a s ⊙ ż_j ⊙ ż_k``. Output row r is the derivative of y that input row
  r carries (exact: the output layer is affine).
"""

from __future__ import annotations

CORE = r"""
/* ------------------------------------------------------------------------------------------- */
/* Tanh-MLP core (boundary_learn.export.c; the numpy core is boundary_learn.export.tanh_core)   */
/* ------------------------------------------------------------------------------------------- */

typedef struct {
    int n_layers;              /* affine layers, the last one linear */
    const int *dims;           /* n_layers + 1 widths: dims[0] inputs ... dims[n_layers] outputs */
    const @W@ *const *wt;      /* wt[k]: W_kᵀ, dims[k] x dims[k + 1], row-major */
    const @W@ *const *b;       /* b[k]: dims[k + 1] */
} @P@_net;

static @A@ @P@_dot(const @W@ *restrict a, const @A@ *restrict b, int n)
{
    @A@ s = 0;
    int i;
    for (i = 0; i < n; ++i) s += a[i] * b[i];
    return s;
}

/* One-output network at x (dims[0]): returns y; grad (dims[0]) if not NULL; along dx (if not
   NULL) *curv = dxᵀ∇²y dx; hess (dims[0]², row-major) if not NULL. */
static @A@ @P@_net1(const @P@_net *net, const @A@ *restrict x, const @A@ *restrict dx,
                    @A@ *restrict grad, @A@ *restrict curv, @A@ *restrict hess)
{
    @A@ act[@P@_SUMW + 1], slope[@P@_SUMW + 1];
    @A@ da[2][@P@_MAXW], dda[2][@P@_MAXW];
    const int nl = net->n_layers, n_in = net->dims[0];
    const @A@ *a_in = x, *da_in = dx, *dda_in = 0;
    int k, o, i, off = 0, cur = 0;
    @A@ y;
    for (k = 0; k < nl - 1; ++k) {
        const int mi = net->dims[k], mo = net->dims[k + 1];
        const @W@ *restrict wt = net->wt[k], *restrict b = net->b[k];
        @A@ *restrict a = act + off, *restrict s = slope + off;
        @A@ *restrict dn = da[cur], *restrict ddn = dda[cur];
        /* z = W a + b (and ż = W ȧ, z̈ = W ä) as axpy over the outputs, then tanh per layer */
        for (o = 0; o < mo; ++o) s[o] = b[o];
        if (dx) for (o = 0; o < mo; ++o) { dn[o] = 0; ddn[o] = 0; }
        for (i = 0; i < mi; ++i) {
            const @W@ *restrict row = wt + (long)i * mo;
            const @A@ ai = a_in[i];
            for (o = 0; o < mo; ++o) s[o] += ai * row[o];
            if (dx) {
                const @A@ di = da_in[i], ddi = dda_in ? dda_in[i] : 0;
                for (o = 0; o < mo; ++o) { dn[o] += di * row[o]; ddn[o] += ddi * row[o]; }
            }
        }
        for (o = 0; o < mo; ++o) a[o] = @P@_TANH(s[o]);
        for (o = 0; o < mo; ++o) s[o] = 1 - a[o] * a[o];
        if (dx) {
            /* ȧ = s ż, ä = s (z̈ − 2 a ż²) */
            for (o = 0; o < mo; ++o) {
                const @A@ zd = dn[o];
                ddn[o] = s[o] * (ddn[o] - 2 * a[o] * zd * zd);
                dn[o] = s[o] * zd;
            }
            da_in = dn;
            dda_in = ddn;
            cur ^= 1;
        }
        a_in = a;
        off += mo;
    }
    {
        const int ml = net->dims[nl - 1];
        const @W@ *wo = net->wt[nl - 1];  /* one output: the column W_oᵀ is contiguous */
        y = net->b[nl - 1][0] + @P@_dot(wo, a_in, ml);
        if (dx) *curv = dda_in ? @P@_dot(wo, dda_in, ml) : 0;
    }
    if (grad || hess) {
        /* reverse pass: g = ∂y/∂a_k from g = w_o; mu_k = g ⊙ s_k = ∂y/∂z_k (kept for hess) */
        @A@ mu[@P@_SUMW + 1], g[2][@P@_MAXW];
        const @A@ *gk;
        int gc = 0;
        for (i = 0; i < net->dims[nl - 1]; ++i) g[1][i] = net->wt[nl - 1][i];
        gk = g[1];
        for (k = nl - 2; k >= 0; --k) {
            const int mi = net->dims[k], mo = net->dims[k + 1];
            const @W@ *restrict wt = net->wt[k];
            @A@ *restrict gn = g[gc], *restrict m = mu + off - mo;
            off -= mo;
            for (o = 0; o < mo; ++o) m[o] = gk[o] * slope[off + o];
            for (i = 0; i < mi; ++i) gn[i] = @P@_dot(wt + (long)i * mo, m, mo);
            gk = gn;
            gc ^= 1;
        }
        if (grad) for (i = 0; i < n_in; ++i) grad[i] = gk[i];
        if (hess) {
            /* ∇²y = Σ_k P_kᵀ diag(−2 a_k ⊙ mu_k) P_k with P_k = ∂z_k/∂x, kept transposed
               (n_in x m_k): P_1ᵀ = W_1ᵀ, P_kᵀ[j] = Σ_i s_(k−1)[i] P_(k−1)ᵀ[j][i] W_kᵀ[i] */
            @A@ pt[2][@P@_MAXW * @P@_MAXIN], c[@P@_MAXW];
            int j, l, pc = 0;
            for (j = 0; j < n_in * n_in; ++j) hess[j] = 0;
            off = 0;
            for (k = 0; k < nl - 1; ++k) {
                const int mi = net->dims[k], mo = net->dims[k + 1];
                const @W@ *restrict wt = net->wt[k];
                @A@ *restrict pk = pt[pc];
                if (k == 0) {
                    for (j = 0; j < n_in * mo; ++j) pk[j] = wt[j];
                } else {
                    const @A@ *restrict pp = pt[pc ^ 1];
                    const @A@ *restrict sp = slope + off - mi;
                    for (j = 0; j < n_in; ++j) {
                        @A@ *restrict row = pk + j * mo;
                        for (o = 0; o < mo; ++o) row[o] = 0;
                        for (i = 0; i < mi; ++i) {
                            const @A@ ci = sp[i] * pp[j * mi + i];
                            const @W@ *restrict wr = wt + (long)i * mo;
                            for (o = 0; o < mo; ++o) row[o] += ci * wr[o];
                        }
                    }
                }
                for (o = 0; o < mo; ++o) c[o] = -2 * act[off + o] * mu[off + o];
                for (j = 0; j < n_in; ++j)
                    for (l = 0; l <= j; ++l) {
                        const @A@ *restrict rj = pk + j * mo, *restrict rl = pk + l * mo;
                        @A@ h = 0;
                        for (o = 0; o < mo; ++o) h += c[o] * rj[o] * rl[o];
                        hess[j * n_in + l] += h;
                    }
                off += mo;
                pc ^= 1;
            }
            for (j = 0; j < n_in; ++j)
                for (l = j + 1; l < n_in; ++l) hess[j * n_in + l] = hess[l * n_in + j];
        }
    }
    return y;
}

/* Second-order forward mode over R stacked rows (see the module docstring). rows: R x dims[0];
   pj, pk: for each second-order row r = nf + 1 + i, the first-order rows (1 ... nf) it pairs;
   out: R x dims[n_layers]. */
static void @P@_fwd(const @P@_net *net, int r_rows, int nf, const int *pj, const int *pk,
                    const @A@ *rows, @A@ *restrict out)
{
    @A@ buf[2][@P@_FWD_ROWS * @P@_MAXW], tz[@P@_MAXW];
    const int nl = net->n_layers;
    const @A@ *a_in = rows;
    int k, o, r, i, cur = 0;
    for (k = 0; k < nl; ++k) {
        const int mi = net->dims[k], mo = net->dims[k + 1];
        const @W@ *restrict wt = net->wt[k], *restrict b = net->b[k];
        @A@ *restrict z = k == nl - 1 ? out : buf[cur];
        for (r = 0; r < r_rows * mo; ++r) z[r] = 0;
        for (i = 0; i < mi; ++i) {  /* each weight row once, against every input row */
            const @W@ *restrict row = wt + (long)i * mo;
            for (r = 0; r < r_rows; ++r) {
                const @A@ ar = a_in[(long)r * mi + i];
                @A@ *restrict zr = z + (long)r * mo;
                for (o = 0; o < mo; ++o) zr[o] += ar * row[o];
            }
        }
        for (o = 0; o < mo; ++o) z[o] += b[o];
        if (k == nl - 1) break;  /* linear output layer */
        for (o = 0; o < mo; ++o) tz[o] = @P@_TANH(z[o]);
        for (o = 0; o < mo; ++o) {
            const @A@ t = tz[o], s = 1 - t * t, m2 = -2 * t * s;
            for (i = 0; i < r_rows - 1 - nf; ++i) {
                const int rr = nf + 1 + i;
                z[rr * mo + o] = s * z[rr * mo + o] + m2 * z[pj[i] * mo + o] * z[pk[i] * mo + o];
            }
            for (r = 1; r <= nf; ++r) z[r * mo + o] *= s;
            z[o] = t;
        }
        a_in = z;
        cur ^= 1;
    }
}
"""

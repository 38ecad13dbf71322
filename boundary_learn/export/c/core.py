"""C99 text of the Tanh-MLP derivative core shared by every generated evaluator.

The same math as :mod:`boundary_learn.export.tanh_core`, written out for a C compiler. ``@P@`` is
replaced by the model's prefix (every symbol of a generated file carries it, so several models
link into one program, even in one unity-build translation unit), ``@W@`` by the weights' type
``@P@_real`` (float or double) and ``@A@`` by the arithmetic type ``@P@_acc`` (always double:
the float variant stores weights in single precision and accumulates in double).

Network (``dims[0]`` inputs, ``n_layers`` affine layers, the last one linear):
``z_k = W_k a_{k-1} + b_k``, ``a_k = tanh z_k`` (hidden), ``y = W_o a_L + b_o``;
weights row-major (out, in), exactly the model file's arrays.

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
/* Tanh-MLP core (boundary_learn.export.c, the numpy core of boundary_learn.export.tanh_core).   */
/* ------------------------------------------------------------------------------------------- */

typedef struct {
    int n_layers;              /* affine layers, the last one linear */
    const int *dims;           /* n_layers + 1 widths: dims[0] inputs ... dims[n_layers] outputs */
    const @W@ *const *w;       /* w[k]: dims[k + 1] x dims[k], row-major */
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
   NULL) *curv = dxᵀ∇²y dx; hess (dims[0]²) if not NULL. */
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
        const @W@ *restrict w = net->w[k], *restrict b = net->b[k];
        @A@ *restrict a = act + off, *restrict s = slope + off;
        for (o = 0; o < mo; ++o) {
            const @W@ *restrict wo = w + (long)o * mi;
            const @A@ z = b[o] + @P@_dot(wo, a_in, mi);
            const @A@ t = @P@_TANH(z), so = 1 - t * t;
            a[o] = t;
            s[o] = so;
            if (dx) {
                const @A@ zd = @P@_dot(wo, da_in, mi);
                const @A@ zdd = dda_in ? @P@_dot(wo, dda_in, mi) : 0;
                da[cur][o] = so * zd;
                dda[cur][o] = so * (zdd - 2 * t * zd * zd);
            }
        }
        a_in = a;
        if (dx) { da_in = da[cur]; dda_in = dda[cur]; cur ^= 1; }
        off += mo;
    }
    {
        const int ml = net->dims[nl - 1];
        const @W@ *wo = net->w[nl - 1];
        y = net->b[nl - 1][0] + @P@_dot(wo, a_in, ml);
        if (dx) *curv = dda_in ? @P@_dot(wo, dda_in, ml) : 0;
    }
    if (grad || hess) {
        /* reverse pass: g = ∂y/∂a_k from g = w_o; mu_k = g ⊙ s_k = ∂y/∂z_k (kept for hess) */
        @A@ mu[@P@_SUMW + 1], g[3][@P@_MAXW];
        const @A@ *gk = g[2];
        int gc = 0;
        for (i = 0; i < net->dims[nl - 1]; ++i) g[2][i] = net->w[nl - 1][i];
        off = 0;
        for (k = 0; k < nl - 1; ++k) off += net->dims[k + 1];
        for (k = nl - 2; k >= 0; --k) {
            const int mi = net->dims[k], mo = net->dims[k + 1];
            const @W@ *restrict w = net->w[k];
            @A@ *restrict gn = g[gc];
            off -= mo;
            for (i = 0; i < mi; ++i) gn[i] = 0;
            for (o = 0; o < mo; ++o) {
                const @A@ m = gk[o] * slope[off + o];
                const @W@ *restrict wo = w + (long)o * mi;
                mu[off + o] = m;
                for (i = 0; i < mi; ++i) gn[i] += m * wo[i];
            }
            gk = gn;
            gc ^= 1;
        }
        if (grad) for (i = 0; i < n_in; ++i) grad[i] = gk[i];
        if (hess) {
            /* ∇²y = Σ_k P_kᵀ diag(−2 a_k ⊙ mu_k) P_k, P_k = ∂z_k/∂x (mo x n_in, row-major) */
            @A@ p[2][@P@_MAXW * @P@_MAXIN];
            @A@ js[@P@_MAXW * @P@_MAXIN];
            int j, l, pc = 0;
            for (j = 0; j < n_in * n_in; ++j) hess[j] = 0;
            off = 0;
            for (k = 0; k < nl - 1; ++k) {
                const int mi = net->dims[k], mo = net->dims[k + 1];
                const @W@ *restrict w = net->w[k];
                @A@ *restrict pk = p[pc];
                if (k == 0) {
                    for (j = 0; j < mo * n_in; ++j) pk[j] = w[j];
                } else {
                    const @A@ *restrict pp = p[pc ^ 1];
                    const @A@ *restrict sp = slope + off - mi;
                    for (i = 0; i < mi; ++i)
                        for (j = 0; j < n_in; ++j) js[i * n_in + j] = sp[i] * pp[i * n_in + j];
                    for (o = 0; o < mo; ++o) {
                        @A@ *restrict row = pk + o * n_in;
                        const @W@ *restrict wo = w + (long)o * mi;
                        for (j = 0; j < n_in; ++j) row[j] = 0;
                        for (i = 0; i < mi; ++i) {
                            const @A@ wi = wo[i];
                            for (j = 0; j < n_in; ++j) row[j] += wi * js[i * n_in + j];
                        }
                    }
                }
                for (o = 0; o < mo; ++o) {
                    const @A@ c = -2 * act[off + o] * mu[off + o];
                    const @A@ *restrict row = pk + o * n_in;
                    for (j = 0; j < n_in; ++j) {
                        const @A@ cj = c * row[j];
                        for (l = 0; l < n_in; ++l) hess[j * n_in + l] += cj * row[l];
                    }
                }
                off += mo;
                pc ^= 1;
            }
        }
    }
    return y;
}

/* Second-order forward mode over R stacked rows (see the module docstring). rows: R x dims[0]
   (overwritten: scratch); pj, pk: for each second-order row r = nf + 1 + i, the first-order rows
   (1 ... nf) it pairs; out: R x dims[n_layers]. */
static void @P@_fwd(const @P@_net *net, int r_rows, int nf, const int *pj, const int *pk,
                    const @A@ *rows, @A@ *restrict out)
{
    @A@ buf[2][@P@_FWD_ROWS * @P@_MAXW];
    const int nl = net->n_layers;
    const @A@ *a_in = rows;
    int k, o, r, cur = 0;
    for (k = 0; k < nl - 1; ++k) {
        const int mi = net->dims[k], mo = net->dims[k + 1];
        const @W@ *restrict w = net->w[k], *restrict b = net->b[k];
        @A@ *restrict z = buf[cur];
        for (r = 0; r < r_rows; ++r)
            for (o = 0; o < mo; ++o)
                z[r * mo + o] = @P@_dot(w + (long)o * mi, a_in + (long)r * mi, mi);
        for (o = 0; o < mo; ++o) {
            const @A@ t = @P@_TANH(z[o] + b[o]), s = 1 - t * t, m2 = -2 * t * s;
            int i;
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
    {
        const int mi = net->dims[nl - 1], mo = net->dims[nl];
        const @W@ *restrict w = net->w[nl - 1], *restrict b = net->b[nl - 1];
        for (r = 0; r < r_rows; ++r)
            for (o = 0; o < mo; ++o)
                out[r * mo + o] = (r == 0 ? b[o] : 0) + @P@_dot(w + (long)o * mi,
                                                                a_in + (long)r * mi, mi);
    }
}
"""

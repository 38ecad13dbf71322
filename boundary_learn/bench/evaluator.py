"""``bench evaluator``: value + gradient + Hessian, closed-form numpy vs torch autograd.

Same network weights, same run. The baseline is what the reference implementation does:
``torch.autograd.functional.hessian`` (plus a jacobian for the gradient) on the torch network on
CPU, float32, one configuration at a time; for batches, ``torch.func.vmap`` over
``torch.func.hessian`` (the fastest autograd path). SCA: Γ(q). JSDF: Γ(q, x) for every link,
∂/∂q and ∂²/∂q² (structured model: per-link networks composed with FK in torch).

``*_directional_*``: what the controller actually evaluates — value, gradient and the curvature
q̇ᵀ∇²Γq̇ along one joint velocity — ours by second-order forward mode (``evaluate_directional``)
vs torch's fastest single-q path for the same three quantities: the faster of ``torch.func``
(``grad`` plus a forward-over-forward ``jvp`` for the curvature; ``*_directional_jvp_us``) and the
full autograd Hessian contracted with q̇ (``*_single_autograd_us``); float32.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from boundary_learn.export.jsdf import StructuredJSDF
from boundary_learn.export.tanh_core import MLPWeights
from boundary_learn.training.torch_fk import torch_forward


def _torch_mlp(net: MLPWeights, dtype: torch.dtype) -> Callable[[torch.Tensor], torch.Tensor]:
    ws = [torch.tensor(w, dtype=dtype) for w in net.weights]
    bs = [torch.tensor(b, dtype=dtype) for b in net.biases]

    def f(x: torch.Tensor) -> torch.Tensor:
        for w, b in zip(ws[:-1], bs[:-1], strict=True):
            x = torch.tanh(x @ w.T + b)
        return x @ ws[-1].T + bs[-1]

    return f


def _median_us(fn: Callable[[], Any], repeats: int, min_time: float = 0.3) -> float:
    fn()
    times = []
    t_end = time.perf_counter() + min_time
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
        if len(times) >= 5 and time.perf_counter() > t_end:
            break
    return float(np.median(times) * 1e6)


def torch_structured(model: StructuredJSDF, dtype: torch.dtype
                     ) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """Torch version of a structured JSDF model Γ(q, x) → (L,) for single q (n,), x (3,)."""
    nets = [_torch_mlp(n, dtype) for n in model.nets]
    base = torch.tensor(model.base, dtype=dtype)
    idx = model.link_idx

    def f(q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        tf = torch_forward(model.tree, q[None], idx)[0]
        out = []
        for i, net in enumerate(nets):
            p = tf[i, :3, :3].T @ (x - tf[i, :3, 3])
            v = net(p)[0]
            if base[i, 3] > 0:
                v = v + torch.sqrt(((p - base[i, :3]) ** 2).sum() + base[i, 3] ** 2) - base[i, 4]
            out.append(v)
        return torch.stack(out)

    return f


def run(sca: Any, jsdf: Any, *, batch: int = 10_000, repeats: int = 200,
        seed: int = 0) -> dict[str, Any]:
    """Time ours vs autograd for the given loaded models (SCAModel, StructuredJSDF)."""
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    q1 = rng.uniform(sca.lower, sca.upper)
    qb = rng.uniform(sca.lower, sca.upper, size=(batch, sca.n_joints))
    res: dict[str, Any] = {"batch": batch, "torch_threads": 1, "torch_dtype": "float32"}
    dq1 = _time_sca(sca, q1, qb, rng, repeats, res)
    jsdf_timed = _time_jsdf(jsdf, q1, dq1, qb, rng, batch, repeats, res)
    res["ratios"] = {
        "sca_single_vs_autograd": res["sca_single_autograd_us"] / res["sca_single_ours_us"],
        "sca_batch_vs_autograd": res["sca_batch_autograd_us_per_q"]
        / res["sca_batch_ours_us_per_q"],
        "sca_directional_vs_autograd": res["sca_directional_autograd_us"]
        / res["sca_directional_ours_us"],
    }
    if jsdf_timed:
        res["ratios"]["jsdf_single_vs_autograd"] = (
            res["jsdf_single_autograd_us"] / res["jsdf_single_ours_us"])
        res["ratios"]["jsdf_batch_vs_autograd"] = (
            res["jsdf_batch_autograd_us_per_q"] / res["jsdf_batch_ours_us_per_q"])
        res["ratios"]["jsdf_directional_vs_autograd"] = (
            res["jsdf_directional_autograd_us"] / res["jsdf_directional_ours_us"])
    return res


def _time_sca(sca: Any, q1: np.ndarray, qb: np.ndarray, rng: np.random.Generator,
              repeats: int, res: dict[str, Any]) -> np.ndarray:
    """The SCA rows of :func:`run` (single, directional, batch; ours and autograd) into
    ``res``; returns the directional q̇ used (the JSDF rows use the same)."""
    batch = len(qb)
    f = _torch_mlp(sca.net, torch.float32)
    imap = getattr(sca, "input_map", None)

    def sca_f(q: torch.Tensor) -> torch.Tensor:
        if imap is not None:  # periodic inputs: the same features in torch
            qp = q[list(imap.periodic)]
            q = torch.cat([q[list(imap.linear)], torch.sin(qp), torch.cos(qp)])
        return f(q[None])[0, 0]

    qt = torch.tensor(q1, dtype=torch.float32)

    def torch_single() -> None:
        sca_f(qt)
        torch.autograd.functional.jacobian(sca_f, qt)
        torch.autograd.functional.hessian(sca_f, qt)

    res["sca_single_ours_us"] = _median_us(lambda: sca.evaluate(q1), repeats)
    res["sca_single_autograd_us"] = _median_us(torch_single, repeats)
    dq1 = rng.uniform(-1.0, 1.0, sca.n_joints)
    dqt = torch.tensor(dq1, dtype=torch.float32)
    sca_grad = torch.func.grad(sca_f)

    def torch_directional() -> None:
        sca_f(qt)
        sca_grad(qt)
        torch.func.jvp(lambda z: torch.func.jvp(sca_f, (z,), (dqt,))[1], (qt,), (dqt,))

    res["sca_directional_ours_us"] = _median_us(lambda: sca.evaluate_directional(q1, dq1),
                                                repeats)
    res["sca_directional_jvp_us"] = _median_us(torch_directional, repeats)
    res["sca_directional_autograd_us"] = min(res["sca_directional_jvp_us"],
                                             res["sca_single_autograd_us"])
    qbt = torch.tensor(qb, dtype=torch.float32)
    hess_v = torch.func.vmap(torch.func.hessian(sca_f))
    grad_v = torch.func.vmap(torch.func.grad(sca_f))
    res["sca_batch_ours_us_per_q"] = _median_us(lambda: sca.evaluate(qb), 5) / batch
    res["sca_batch_autograd_us_per_q"] = _median_us(
        lambda: (f(qbt) if imap is None else torch.func.vmap(sca_f)(qbt), grad_v(qbt),
                 hess_v(qbt)), 5) / batch
    return dq1


def _time_jsdf(jsdf: Any, q1: np.ndarray, dq1: np.ndarray, qb: np.ndarray,
               rng: np.random.Generator, batch: int, repeats: int,
               res: dict[str, Any]) -> bool:
    """The JSDF rows of :func:`run` (one (q, x), all links; directional; batch) into ``res``;
    False (nothing timed) for a JSDF form without a torch twin."""
    x1 = np.array([0.4, -0.2, 0.5])
    jf = torch_structured(jsdf, torch.float32) if isinstance(jsdf, StructuredJSDF) else None
    if jf is None:
        return False
    qt = torch.tensor(q1, dtype=torch.float32)
    dqt = torch.tensor(dq1, dtype=torch.float32)
    xt = torch.tensor(x1, dtype=torch.float32)

    def jsdf_single() -> None:
        jf(qt, xt)
        torch.autograd.functional.jacobian(lambda z: jf(z, xt), qt)
        torch.autograd.functional.hessian(lambda z: jf(z, xt).sum(), qt)  # one link's worth
        for i in range(jsdf.n_links - 1):
            torch.autograd.functional.hessian(lambda z, i=i: jf(z, xt)[i], qt)

    res["jsdf_single_ours_us"] = _median_us(lambda: jsdf.evaluate(q1, x1), repeats)
    res["jsdf_single_autograd_us"] = _median_us(jsdf_single, max(5, repeats // 20))
    jq = torch.func.jacrev(lambda z: jf(z, xt))

    def jsdf_directional() -> None:
        jq(qt)
        torch.func.jvp(lambda z: torch.func.jvp(lambda w: jf(w, xt), (z,), (dqt,))[1],
                       (qt,), (dqt,))

    res["jsdf_directional_ours_us"] = _median_us(
        lambda: jsdf.evaluate_directional(q1, dq1, x1), repeats)
    res["jsdf_directional_jvp_us"] = _median_us(jsdf_directional, max(5, repeats // 4))
    res["jsdf_directional_autograd_us"] = min(res["jsdf_directional_jvp_us"],
                                              res["jsdf_single_autograd_us"])
    nb = min(batch, 2000)
    xb = rng.uniform(-0.6, 0.8, size=(nb, 3))
    res["jsdf_batch"] = nb
    res["jsdf_batch_ours_us_per_q"] = _median_us(lambda: jsdf.evaluate(qb[:nb], xb), 3) / nb
    jh = torch.func.vmap(torch.func.jacfwd(torch.func.jacrev(jf)), in_dims=(0, 0))
    qbt2 = torch.tensor(qb[:nb], dtype=torch.float32)
    xbt = torch.tensor(xb, dtype=torch.float32)
    res["jsdf_batch_autograd_us_per_q"] = _median_us(lambda: jh(qbt2, xbt), 3) / nb
    return True

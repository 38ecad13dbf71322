"""Tanh MLPs in PyTorch, with input normalisation, and their export to closed-form numpy weights.

Inputs are normalised as ``u = (x − centre) / scale`` (joint limits for q: centre = mid-range,
scale = half-range) and outputs scaled by ``out_scale``; both are folded into the first and last
layers on export, so the exported network maps raw inputs (rad, m) to raw outputs. With
``periodic`` joints the network's inputs are the features of
:class:`~boundary_learn.export.input_map.PeriodicInputMap` ([normalised q_linear, sin q_periodic,
cos q_periodic]); the export folds the normalisation of the linear joints only and maps the raw
features, so the numpy evaluator applies the same map to raw q.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
import torch
from torch import nn

from boundary_learn.export.mlp import MLPWeights


class TanhMLP(nn.Module):
    """Fully connected network with Tanh hidden activations and a linear output (C^∞).

    Args:
        widths: layer widths including input and output, e.g. ``(7, 80, 50, 30, 10, 2)``.
        in_center, in_scale: input normalisation (one per raw input: widths[0], or the number
            of joints with ``periodic``).
        out_scale: multiplies the outputs (e.g. a distance clip in metres).
        periodic: indices of inputs fed as (sin, cos) (full-turn joints); widths[0] is then the
            feature count, joints + len(periodic).
    """

    def __init__(
        self,
        widths: Sequence[int],
        in_center: np.ndarray | None = None,
        in_scale: np.ndarray | None = None,
        out_scale: float = 1.0,
        periodic: Sequence[int] = (),
    ) -> None:
        super().__init__()
        if len(widths) < 2 or min(widths) < 1:
            raise ValueError(f"invalid widths {widths}")
        self.widths = tuple(int(w) for w in widths)
        n_raw = self.widths[0] - len(set(periodic))
        self.periodic = tuple(sorted({int(j) for j in periodic}))
        self.linear = tuple(j for j in range(n_raw) if j not in self.periodic)
        if self.periodic and (self.periodic[0] < 0 or self.periodic[-1] >= n_raw):
            raise ValueError(f"periodic inputs {self.periodic} outside 0..{n_raw - 1}")
        self.layers = nn.ModuleList(
            nn.Linear(a, b) for a, b in zip(self.widths[:-1], self.widths[1:], strict=True)
        )
        c = np.zeros(n_raw) if in_center is None else np.asarray(in_center, dtype=np.float64)
        s = np.ones(n_raw) if in_scale is None else np.asarray(in_scale, dtype=np.float64)
        self.register_buffer("in_center", torch.tensor(c, dtype=torch.float32))
        self.register_buffer("in_scale", torch.tensor(s, dtype=torch.float32))
        self.register_buffer("out_scale", torch.tensor(float(out_scale), dtype=torch.float32))
        for lin in self.linears:
            nn.init.xavier_uniform_(lin.weight, gain=5.0 / 3.0)
            nn.init.zeros_(lin.bias)

    @property
    def linears(self) -> list[nn.Linear]:
        return [cast(nn.Linear, m) for m in self.layers]

    in_center: torch.Tensor
    in_scale: torch.Tensor
    out_scale: torch.Tensor

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = (x - self.in_center) / self.in_scale
        if self.periodic:
            lin_i, per_i = list(self.linear), list(self.periodic)
            xp = x[:, per_i]
            a = torch.cat([a[:, lin_i], torch.sin(xp), torch.cos(xp)], dim=1)
        for lin in self.layers[:-1]:
            a = torch.tanh(lin(a))
        return self.layers[-1](a) * self.out_scale

    def export(self, output_combination: np.ndarray | None = None) -> MLPWeights:
        """Float64 weights with normalisation folded in.

        ``output_combination`` (k, n_out) replaces the outputs by linear combinations, e.g.
        ``[[1, -1]]`` for the classification boundary Γ = γ₁ − γ₂.
        """
        ws = [lin.weight.detach().cpu().double().numpy().copy() for lin in self.linears]
        bs = [lin.bias.detach().cpu().double().numpy().copy() for lin in self.linears]
        c = self.in_center.detach().cpu().double().numpy()
        s = self.in_scale.detach().cpu().double().numpy()
        if self.periodic:  # fold the normalisation of the linear joints (the first columns)
            lin = list(self.linear)
            nl = len(lin)
            ws[0][:, :nl] = ws[0][:, :nl] / s[None, lin]
            bs[0] = bs[0] - ws[0][:, :nl] @ c[lin]
        else:
            ws[0] = ws[0] / s[None, :]
            bs[0] = bs[0] - ws[0] @ c
        k = float(self.out_scale)
        ws[-1] = ws[-1] * k
        bs[-1] = bs[-1] * k
        if output_combination is not None:
            comb = np.asarray(output_combination, dtype=np.float64)
            ws[-1] = comb @ ws[-1]
            bs[-1] = comb @ bs[-1]
        return MLPWeights(tuple(ws), tuple(bs))

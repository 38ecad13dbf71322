"""Tanh MLPs in PyTorch, with input normalisation, and their export to closed-form numpy weights.

Inputs are normalised as ``u = (x − centre) / scale`` (joint limits for q: centre = mid-range,
scale = half-range) and outputs scaled by ``out_scale``; both are folded into the first and last
layers on export, so the exported network maps raw inputs (rad, m) to raw outputs.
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
        in_center, in_scale: input normalisation (length = widths[0]).
        out_scale: multiplies the outputs (e.g. a distance clip in metres).
    """

    def __init__(
        self,
        widths: Sequence[int],
        in_center: np.ndarray | None = None,
        in_scale: np.ndarray | None = None,
        out_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if len(widths) < 2 or min(widths) < 1:
            raise ValueError(f"invalid widths {widths}")
        self.widths = tuple(int(w) for w in widths)
        self.layers = nn.ModuleList(
            nn.Linear(a, b) for a, b in zip(self.widths[:-1], self.widths[1:], strict=True)
        )
        c = np.zeros(widths[0]) if in_center is None else np.asarray(in_center, dtype=np.float64)
        s = np.ones(widths[0]) if in_scale is None else np.asarray(in_scale, dtype=np.float64)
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

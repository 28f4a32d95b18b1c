"""Local fusion: the descriptor encoder and the learnable-Fourier-feature geometry encoder."""
from __future__ import annotations

import math

import torch
from torch import nn


def mlp(channels: list[int]) -> nn.Sequential:
    """Linear/ReLU alternating, no activation after the last Linear (indices 0, 2, 4, ...)."""
    layers: list[nn.Module] = []
    for i in range(1, len(channels)):
        layers.append(nn.Linear(channels[i - 1], channels[i]))
        if i < len(channels) - 1:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class DescriptorEncoder(nn.Module):
    """``x + MLP(x)``: (..., D) -> (..., D)."""

    def __init__(self, dim: int, layers: tuple[int, ...]):
        super().__init__()
        self.encoder = mlp([dim, *layers, dim])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.encoder(x)


class LearnableFourierEncoder(nn.Module):
    """Per-group learnable Fourier features followed by an MLP: (..., G) -> (..., D).

    Group g reads ``groups[g]`` consecutive columns, projects them with ``Wr_list[g]`` of shape
    (f_g / 2, in_g), initialised N(0, gamma_g^-2), and emits ``[cos, sin] / sqrt(f_g)``.
    """

    def __init__(self, groups: tuple[int, ...], dims: tuple[int, ...],
                 gammas: tuple[float, ...], layers: tuple[int, ...], out_dim: int):
        super().__init__()
        self.groups = tuple(groups)
        self.Wr_list = nn.ParameterList(
            nn.Parameter(torch.randn(f // 2, g) / gamma) for g, f, gamma in zip(groups, dims, gammas)
        )
        self.scales = tuple(1.0 / math.sqrt(f) for f in dims)
        self.mlp = mlp([sum(dims), *layers, out_dim])

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        feats = []
        for part, w, scale in zip(torch.split(k, self.groups, dim=-1), self.Wr_list, self.scales):
            proj = part @ w.t()
            feats.append(torch.cat([torch.cos(proj), torch.sin(proj)], dim=-1) * scale)
        return self.mlp(torch.cat(feats, dim=-1))

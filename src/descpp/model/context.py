"""Context aggregation: the Mamba-AFTs layer and the ablation's comparison blocks.

Every block maps (B, N, D) -> (B, N, D) and is wrapped by :class:`ContextLayer`
(residual + LayerNorm, then the FFN block), as in the released checkpoints.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .encoders import mlp
from .mamba import Mamba

EPS = 1e-6


def gaussian_neighbourhood(xy: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Weights ``exp(-|p_i - p_j|^2 / (2 sigma_i^2))`` of every keypoint j in the neighbourhood of i.

    Args:
        xy: (B, N, 2) positions; sigma: (B, N) widths > 0, in the units of ``xy``.
    Returns:
        (B, N, N) float32, row i for keypoint i (1 on the diagonal).
    """
    xy = xy.float()
    sq = (xy * xy).sum(-1)
    d2 = (sq[..., :, None] + sq[..., None, :] - 2 * xy @ xy.transpose(-1, -2)).clamp_min(0)
    return torch.exp(-d2 / (2 * sigma.float()[..., None] ** 2))


class AFTSimple(nn.Module):
    """Attention-free transformer (AFT-Simple) with its own residual + LayerNorm.

    ``forward(x, mask, neighbourhood)``: x (B, N, D); mask (B, N) True for real rows; with
    ``neighbourhood`` (B, N, N) weights (:func:`gaussian_neighbourhood`) row i pools
    ``sum_j n_ij exp(k_j) v_j / sum_j n_ij exp(k_j)`` (per channel) instead of the softmax over all N.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)
        self.layer_norm = nn.LayerNorm(dim, eps=EPS)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None,
                neighbourhood: torch.Tensor | None = None) -> torch.Tensor:
        key = self.key(x)
        if mask is not None:  # padded rows take no part in the context
            key = key.masked_fill(~mask[..., None], float("-inf"))
        if neighbourhood is None:
            weights = torch.softmax(key, dim=1)                    # over the N keypoints
            context = (weights * self.value(x)).sum(dim=1, keepdim=True)
        else:
            # shifted by the channel's maximum over all N as the softmax is: exp stays <= 1, and a
            # neighbourhood's sum stays above 0 unless its keys lie ~80 below that maximum
            e = torch.exp(key - key.amax(dim=1, keepdim=True))
            n = neighbourhood.to(e.dtype)
            den = (n @ e).clamp_min(torch.finfo(e.dtype).tiny)
            context = (n @ (e * self.value(x))) / den
        y = self.proj(torch.sigmoid(self.query(x)) * context)
        return self.layer_norm(y + x)


class MambaAFTMixer(Mamba):
    """Mamba and AFT branches in parallel, fused by a per-keypoint softmax gate.

    It *is* the Mamba branch plus ``aft`` and ``fuse_score``, because the released checkpoints
    keep the Mamba parameters directly under ``mamba_aft_mixer.``.
    """

    def __init__(self, dim: int, d_state: int, d_conv: int, expand: int, scan_backend: str):
        super().__init__(dim, d_state, d_conv, expand, scan_backend)
        self.aft = AFTSimple(dim)
        self.fuse_score = nn.Linear(2 * dim, 2)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None,
                neighbourhood: torch.Tensor | None = None) -> torch.Tensor:
        aft_out = self.aft(x, mask, neighbourhood)
        mamba_out = super().forward(x)  # causal: padding at the end cannot reach real rows
        # softmax over the two scores = sigmoid of their difference: one lerp, no concatenation
        w, b = self.fuse_score.weight, self.fuse_score.bias
        diff, d = w[0] - w[1], aft_out.shape[-1]
        logit = F.linear(aft_out, diff[None, :d], b[:1] - b[1:]) + F.linear(mamba_out, diff[None, d:])
        dtype = aft_out.dtype  # under autocast the branches differ (LayerNorm runs in float32)
        return torch.lerp(mamba_out.to(dtype), aft_out, torch.sigmoid(logit).to(dtype))


class MultiHeadSelfAttention(nn.Module):
    """Vanilla multi-head self-attention (the ablation's Transformer), O(N^2)."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, num_heads, batch_first=True)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        pad = None if mask is None else ~mask
        return self.attn(x, x, x, key_padding_mask=pad, need_weights=False)[0]


class FeedForward(nn.Module):
    """``LayerNorm(y + MLP([D, 2D, D])(y))``."""

    def __init__(self, dim: int):
        super().__init__()
        self.mlp = mlp([dim, 2 * dim, dim])
        self.layer_norm = nn.LayerNorm(dim, eps=EPS)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return self.layer_norm(y + self.mlp(y))


class ContextLayer(nn.Module):
    """One context layer: mixer, dropout, ``norm1(out + x)``, FFN."""

    def __init__(self, block: str, dim: int, d_state: int, d_conv: int, expand: int,
                 num_heads: int, dropout: float, scan_backend: str):
        super().__init__()
        if block == "mamba-afts":
            self.mamba_aft_mixer = MambaAFTMixer(dim, d_state, d_conv, expand, scan_backend)
        elif block == "aft":
            self.aft = AFTSimple(dim)
        elif block == "transformer":
            self.attention = MultiHeadSelfAttention(dim, num_heads)
        elif block == "mamba":
            self.mamba = Mamba(dim, d_state, d_conv, expand, scan_backend)
        else:
            raise ValueError(f"unknown context block {block!r}")
        self.mixer_name = next(iter(self._modules))
        self.dropout = nn.Dropout(dropout)
        self.norm1 = nn.LayerNorm(dim, eps=EPS)
        self.ffn = FeedForward(dim)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None,
                neighbourhood: torch.Tensor | None = None) -> torch.Tensor:
        """``neighbourhood``: (B, N, N) weights for the AFT pooling (mamba-afts and aft blocks)."""
        mixer = getattr(self, self.mixer_name)
        if self.mixer_name == "mamba":
            out = mixer(x)  # Mamba alone is causal
        elif self.mixer_name == "attention":
            out = mixer(x, mask)
        else:
            out = mixer(x, mask, neighbourhood)
        return self.ffn(self.norm1(self.dropout(out) + x))


class ContextStack(nn.Module):
    def __init__(self, layers: list[ContextLayer]):
        super().__init__()
        self.layers = nn.ModuleList(layers)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None,
                neighbourhood: torch.Tensor | None = None) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, mask, neighbourhood)
        return x

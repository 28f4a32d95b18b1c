"""The Desc++ module: ``forward(descriptors, keypoints) -> enhanced``."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..config import ModelConfig
from .context import EPS, ContextLayer, ContextStack
from .encoders import DescriptorEncoder, LearnableFourierEncoder


def straight_through_sign(x: torch.Tensor) -> torch.Tensor:
    """sign(x) in {-1, +1} (0 -> +1) in the forward pass, identity gradient."""
    hard = torch.where(x >= 0, torch.ones_like(x), -torch.ones_like(x))
    return x + (hard - x).detach()


class DescPP(nn.Module):
    """Desc++ on network-ready inputs.

    Args of ``forward``:
        descriptors: (N, D) or (B, N, D) float, ±1 for binary presets.
        keypoints: (N, G) or (B, N, G) normalised geometry, rows already in Z-order.
    Returns (same leading shape, D): tanh values for binary presets (binarise with
    :func:`straight_through_sign` or ``>= 0``), unit vectors for float presets.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        d = config.descriptor_dim
        self.denc = DescriptorEncoder(d, config.denc_layers)
        self.kenc = LearnableFourierEncoder(config.lff_groups, config.lff_dims, config.lff_gammas,
                                            config.kenc_layers, d)
        self.dropout = nn.Dropout(config.dropout)
        self.layer_norm = nn.LayerNorm(d, eps=EPS)
        self.attn_proj = ContextStack([
            ContextLayer(config.block, d, config.d_state, config.d_conv, config.expand,
                         config.num_heads, config.dropout, config.scan_backend)
            for _ in range(config.num_layers)
        ])
        self.final_proj = nn.Linear(d, d)

    def forward(self, descriptors: torch.Tensor, keypoints: torch.Tensor) -> torch.Tensor:
        squeeze = descriptors.dim() == 2
        if squeeze:
            descriptors, keypoints = descriptors[None], keypoints[None]
        if descriptors.shape[1] == 0 and not torch.compiler.is_compiling():  # no keypoints
            out = descriptors.new_zeros(descriptors.shape, dtype=torch.float32)
            return out[0] if squeeze else out
        x = self.denc(descriptors) + self.kenc(keypoints)
        x = self.layer_norm(self.dropout(x))
        x = self.final_proj(self.attn_proj(x)).float()  # the output activation runs in fp32
        x = torch.tanh(x) if self.config.binary else F.normalize(x, dim=-1)
        return x[0] if squeeze else x

    def set_scan_backend(self, backend: str) -> "DescPP":
        """Use ``backend`` for every Mamba scan in the network (see :mod:`descpp.ops.scan`)."""
        from .mamba import Mamba

        for m in self.modules():
            if isinstance(m, Mamba):
                m.scan_backend = backend
        return self

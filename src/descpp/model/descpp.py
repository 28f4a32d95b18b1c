"""The Desc++ module: ``forward(descriptors, keypoints) -> enhanced``."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..config import ModelConfig
from .context import EPS, ContextLayer, ContextStack, gaussian_neighbourhood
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
        mask: optional (B, N) bool, True for real rows: images of different N padded *at the end*
            to one batch (the padded rows' outputs are meaningless; the real rows' equal those of
            an unpadded forward).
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
        # not a parameter and not saved: the checkpoint keys stay the authors'
        self.register_buffer("geometry_mask", torch.tensor([0.0 if c in config.blind_geometry else 1.0
                                                            for c in config.geometry]), persistent=False)
        self.reset_to_identity()

    @torch.no_grad()
    def reset_to_identity(self) -> None:
        """Start training from the raw descriptors (the init of every model built here).

        Every residual branch's last layer (descriptor MLP, geometry MLP, AFT and Mamba output
        projections, FFNs) starts at zero and ``final_proj`` at the identity, so the untrained
        output is ``tanh(LayerNorm(x))``: the input's bits for binary presets, and
        ``normalize(x - mean(x))`` for float ones. The booster loss then starts at 0, whereas a
        random projection of the input (PyTorch's default init) starts far below the raw
        descriptors and takes a long training run to climb back.
        """
        def zero(linear: nn.Linear) -> None:
            linear.weight.zero_()
            if linear.bias is not None:
                linear.bias.zero_()

        zero(self.denc.encoder[-1])
        zero(self.kenc.mlp[-1])
        for layer in self.attn_proj.layers:
            mixer = getattr(layer, layer.mixer_name)
            for m in mixer.modules():  # AFT ``proj``, Mamba and attention ``out_proj``
                for name in ("proj", "out_proj"):
                    if isinstance(getattr(m, name, None), nn.Linear):
                        zero(getattr(m, name))
            zero(layer.ffn.mlp[-1])
        self.final_proj.weight.copy_(torch.eye(self.final_proj.in_features))
        self.final_proj.bias.zero_()

    def forward(self, descriptors: torch.Tensor, keypoints: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        squeeze = descriptors.dim() == 2
        if squeeze:
            descriptors, keypoints = descriptors[None], keypoints[None]
        if not (torch.compiler.is_compiling() or torch.jit.is_tracing()) and descriptors.shape[1] == 0:
            out = descriptors.new_zeros(descriptors.shape, dtype=torch.float32)
            return out[0] if squeeze else out
        neighbourhood = self.neighbourhood(keypoints) if self.config.context_radius > 0 else None
        if self.config.blind_geometry:
            keypoints = keypoints * self.geometry_mask.to(keypoints.dtype)
        x = self.denc(descriptors) + self.kenc(keypoints)
        x = self.layer_norm(self.dropout(x))
        x = self.final_proj(self.attn_proj(x, mask, neighbourhood)).float()  # the output activation runs in fp32
        x = torch.tanh(x) if self.config.binary else F.normalize(x, dim=-1)
        return x[0] if squeeze else x

    def neighbourhood(self, keypoints: torch.Tensor) -> torch.Tensor:
        """(B, N, G) geometry inputs (as given, blinded columns included) -> (B, N, N) weights of
        the local AFT pooling: Gaussian, ``config.context_radius`` times each keypoint's scale wide."""
        cols = self.config.geometry
        sigma = keypoints.new_full(keypoints.shape[:-1], self.config.context_radius, dtype=torch.float32)
        if "scale" in cols:
            sigma = sigma * keypoints[..., cols.index("scale")].float().abs().clamp_min(EPS)
        return gaussian_neighbourhood(keypoints[..., :2], sigma)

    def set_scan_backend(self, backend: str) -> "DescPP":
        """Use ``backend`` for every Mamba scan in the network (see :mod:`descpp.ops.scan`)."""
        from .mamba import Mamba

        for m in self.modules():
            if isinstance(m, Mamba):
                m.scan_backend = backend
        return self

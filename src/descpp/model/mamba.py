"""The Mamba-1 branch (no biases on the in/out projections), CPU-friendly."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..ops import fused
from ..ops.scan import exporting, fused_kernels_available, selective_scan


class Mamba(nn.Module):
    """Selective state-space mixer over the keypoint sequence: (B, N, D) -> (B, N, D)."""

    def __init__(self, dim: int, d_state: int = 16, d_conv: int = 3, expand: int = 2,
                 scan_backend: str = "auto"):
        super().__init__()
        inner = expand * dim
        self.dt_rank = -(-dim // 16)
        self.d_state = d_state
        self.scan_backend = scan_backend
        self.in_proj = nn.Linear(dim, 2 * inner, bias=False)
        self.conv1d = nn.Conv1d(inner, inner, d_conv, groups=inner, padding=d_conv - 1)
        self.x_proj = nn.Linear(inner, self.dt_rank + 2 * d_state, bias=False)
        self.dt_proj = nn.Linear(self.dt_rank, inner)
        self.out_proj = nn.Linear(inner, dim, bias=False)
        self.A_log = nn.Parameter(torch.log(torch.arange(1, d_state + 1).float()).repeat(inner, 1))
        self.D = nn.Parameter(torch.ones(inner))
        self._init_dt()

    @torch.no_grad()
    def _init_dt(self, dt_min: float = 1e-3, dt_max: float = 0.1):
        # Mamba's initialisation: dt log-uniform in [dt_min, dt_max], stored as softplus^-1.
        nn.init.uniform_(self.dt_proj.weight, -self.dt_rank ** -0.5, self.dt_rank ** -0.5)
        dt = torch.exp(torch.rand(self.dt_proj.bias.shape) * (math.log(dt_max) - math.log(dt_min))
                       + math.log(dt_min)).clamp(min=1e-4)
        self.dt_proj.bias.copy_(dt + torch.log(-torch.expm1(-dt)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self._use_fused(x):
            return self._forward_fused(x)
        n = x.shape[1]
        xz = self.in_proj(x)
        u, z = xz.chunk(2, dim=-1)
        u = self.conv1d(u.transpose(1, 2))[..., :n].transpose(1, 2)
        u = F.silu(u)
        dt, B, C = torch.split(self.x_proj(u), [self.dt_rank, self.d_state, self.d_state], dim=-1)
        delta = F.softplus(self.dt_proj(dt).float())
        A = -torch.exp(self.A_log.float())
        y = selective_scan(u, delta, A, B, C, self.D, backend=self.scan_backend)
        return self.out_proj(y.to(x.dtype) * F.silu(z))

    def _use_fused(self, x: torch.Tensor) -> bool:
        """The fused operators (with their backward) run on CPU: eager with the numba scan; with
        the ``op`` backend also inside torch.compile and TorchScript traces (their graphs call the
        operators by name). Not for ONNX, whose export records the chunked scan."""
        if x.device.type != "cpu" or not fused_kernels_available():
            return False
        if self.scan_backend == "op":
            return not torch.onnx.is_in_onnx_export()
        return self.scan_backend in ("auto", "numba") and not exporting()

    def _forward_fused(self, x: torch.Tensor) -> torch.Tensor:
        """Same result and gradients as the generic path (to float32 rounding), without its layout copies."""
        if torch.is_grad_enabled() or exporting():
            conv_silu, scan_gated = torch.ops.descpp.mamba_conv_silu, torch.ops.descpp.mamba_scan_gated
        else:  # the operators' own kernels, without their dispatch (~0.1 ms a call)
            conv_silu, scan_gated = fused.conv_silu_kernel, fused.scan_gated_kernel
        xz = self.in_proj(x).float()
        u = conv_silu(xz, self.conv1d.weight[:, 0].T, self.conv1d.bias)
        y = scan_gated(u, self.x_proj(u).float(), self.dt_proj.weight.T, self.dt_proj.bias,
                       -torch.exp(self.A_log.float()).T, self.D, xz)
        return self.out_proj(y.to(x.dtype))

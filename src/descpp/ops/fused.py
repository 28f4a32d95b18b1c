"""The Mamba branch's fused inference kernels as registered operators.

``descpp::mamba_conv_silu`` and ``descpp::mamba_scan_gated`` run the numba kernels of
:mod:`descpp.ops.mamba_numba`. As operators, eager calls and ``torch.compile`` graphs run the same
kernels: inductor sees each as one opaque call and fuses the work around them. Inference only (no
autograd formula): training takes the generic path of :class:`descpp.model.mamba.Mamba`.
"""
from __future__ import annotations

import torch


def _np(t: torch.Tensor):
    return t.detach().float().contiguous().numpy()


@torch.library.custom_op("descpp::mamba_conv_silu", mutates_args=())
def conv_silu(xz: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """SiLU(causal depthwise conv) of the first E channels of ``xz``.

    Args: xz (Bt, L, >= E); weight (K, E), taps first, the last at the current step; bias (E,).
    Returns (Bt, L, E) float32.
    """
    from . import mamba_numba

    return torch.from_numpy(mamba_numba.conv_silu(_np(xz), _np(weight), _np(bias), weight.shape[1]))


@conv_silu.register_fake
def _(xz, weight, bias):
    return xz.new_empty(xz.shape[0], xz.shape[1], weight.shape[1], dtype=torch.float32)


@torch.library.custom_op("descpp::mamba_scan_gated", mutates_args=())
def scan_gated(u: torch.Tensor, x_dbl: torch.Tensor, dt_weight: torch.Tensor, dt_bias: torch.Tensor,
               A_t: torch.Tensor, D: torch.Tensor, xz: torch.Tensor) -> torch.Tensor:
    """``selective_scan(u, softplus(dt_proj(dt)), A, B, C, D) * SiLU(z)``.

    Args: u (Bt, L, E); x_dbl (Bt, L, R + 2S) = [dt | B | C]; dt_weight (R, E) (dt_proj's weight
    transposed); dt_bias (E,); A_t (S, E) (A transposed); D (E,); xz (Bt, L, 2E), z its second half.
    Returns y (Bt, L, E) float32.
    """
    from . import mamba_numba

    return torch.from_numpy(mamba_numba.scan_gated(*(_np(t) for t in (u, x_dbl, dt_weight, dt_bias, A_t, D, xz))))


@scan_gated.register_fake
def _(u, x_dbl, dt_weight, dt_bias, A_t, D, xz):
    return u.new_empty(u.shape, dtype=torch.float32)

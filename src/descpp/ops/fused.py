"""The Mamba branch's fused kernels (inference and training) as registered operators.

``descpp::mamba_conv_silu`` and ``descpp::mamba_scan_gated`` run the numba kernels of
:mod:`descpp.ops.mamba_numba`. As operators, eager calls and ``torch.compile`` graphs run the same
kernels: inductor sees each as one opaque call and fuses the work around them. Their backward
operators (``*_backward``, numba too) recompute what they need instead of saving it. Eager code
without autograd may call ``conv_silu_kernel`` and ``scan_gated_kernel`` directly: the same
functions without the operators' Python dispatch (~0.1 ms a call).
"""
from __future__ import annotations

import torch


def _np(t: torch.Tensor):
    return t.detach().float().contiguous().numpy()


def conv_silu_kernel(xz: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """SiLU(causal depthwise conv) of the first E channels of ``xz``.

    Args: xz (Bt, L, >= E); weight (K, E), taps first, the last at the current step; bias (E,).
    Returns (Bt, L, E) float32.
    """
    from . import mamba_numba
    from .threads import torch_threads

    with torch_threads():
        return torch.from_numpy(mamba_numba.conv_silu(_np(xz), _np(weight), _np(bias), weight.shape[1]))


conv_silu = torch.library.custom_op("descpp::mamba_conv_silu", conv_silu_kernel, mutates_args=())


@conv_silu.register_fake
def _(xz, weight, bias):
    return xz.new_empty(xz.shape[0], xz.shape[1], weight.shape[1], dtype=torch.float32)


def scan_gated_kernel(u: torch.Tensor, x_dbl: torch.Tensor, dt_weight: torch.Tensor, dt_bias: torch.Tensor,
                      A_t: torch.Tensor, D: torch.Tensor, xz: torch.Tensor) -> torch.Tensor:
    """``selective_scan(u, softplus(dt_proj(dt)), A, B, C, D) * SiLU(z)``.

    Args: u (Bt, L, E); x_dbl (Bt, L, R + 2S) = [dt | B | C]; dt_weight (R, E) (dt_proj's weight
    transposed); dt_bias (E,); A_t (S, E) (A transposed); D (E,); xz (Bt, L, 2E), z its second half.
    Returns y (Bt, L, E) float32.
    """
    from . import mamba_numba
    from .threads import torch_threads

    with torch_threads():
        return torch.from_numpy(mamba_numba.scan_gated(*(_np(t) for t in (u, x_dbl, dt_weight, dt_bias, A_t, D, xz))))


scan_gated = torch.library.custom_op("descpp::mamba_scan_gated", scan_gated_kernel, mutates_args=())


@scan_gated.register_fake
def _(u, x_dbl, dt_weight, dt_bias, A_t, D, xz):
    return u.new_empty(u.shape, dtype=torch.float32)


@torch.library.custom_op("descpp::mamba_conv_silu_backward", mutates_args=())
def conv_silu_backward(xz: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                       gu: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gradients of ``descpp::mamba_conv_silu`` w.r.t. (xz, weight, bias)."""
    from . import mamba_numba
    from .threads import torch_threads

    with torch_threads() as workers:
        gxz, gw, gb = mamba_numba.conv_silu_backward(_np(xz), _np(weight), _np(bias), _np(gu), workers)
    return torch.from_numpy(gxz), torch.from_numpy(gw), torch.from_numpy(gb)


@conv_silu_backward.register_fake
def _(xz, weight, bias, gu):
    return (xz.new_empty(xz.shape, dtype=torch.float32), weight.new_empty(weight.shape, dtype=torch.float32),
            bias.new_empty(bias.shape, dtype=torch.float32))


@torch.library.custom_op("descpp::mamba_scan_gated_backward", mutates_args=())
def scan_gated_backward(u: torch.Tensor, x_dbl: torch.Tensor, dt_weight: torch.Tensor, dt_bias: torch.Tensor,
                        A_t: torch.Tensor, D: torch.Tensor, xz: torch.Tensor, gy: torch.Tensor) -> list[torch.Tensor]:
    """Gradients of ``descpp::mamba_scan_gated`` w.r.t. (u, x_dbl, dt_weight, dt_bias, A_t, D, xz)."""
    from . import mamba_numba
    from .threads import torch_threads

    args = [_np(t) for t in (u, x_dbl, dt_weight, dt_bias, A_t, D, xz, gy)]
    with torch_threads() as workers:
        return [torch.from_numpy(g) for g in mamba_numba.scan_gated_backward(*args, workers)]


@scan_gated_backward.register_fake
def _(u, x_dbl, dt_weight, dt_bias, A_t, D, xz, gy):
    return [t.new_empty(t.shape, dtype=torch.float32) for t in (u, x_dbl, dt_weight, dt_bias, A_t, D, xz)]


def _save_inputs(ctx, inputs, output):
    ctx.save_for_backward(*inputs)


def _conv_silu_grad(ctx, gu):
    return tuple(torch.ops.descpp.mamba_conv_silu_backward(*ctx.saved_tensors, gu))


def _scan_gated_grad(ctx, gy):
    return tuple(torch.ops.descpp.mamba_scan_gated_backward(*ctx.saved_tensors, gy))


conv_silu.register_autograd(_conv_silu_grad, setup_context=_save_inputs)
scan_gated.register_autograd(_scan_gated_grad, setup_context=_save_inputs)

"""FastAP's two soft histograms in one pass over the (A, M) similarity matrix (numba, CPU), with
their backward.

Built from torch ops (:func:`descpp.train.loss.soft_histogram` on
:func:`descpp.train.loss.descriptor_distances`), the distances and each histogram take about a dozen
passes over (A, M) tensors (the affine map from dot products, scale, clamp, floor, the mask cast,
two scatters, their backward gathers) plus the positives' count; each pass also allocates a fresh
(A, M) buffer, whose pages fault in on first touch. At A = M = 1024 they were most of a CPU
training step. Here one parallel loop over the anchors reads each dot product and its two masks
once, and the backward is one more pass. The results equal the torch ops' up to summation order
(the bin arithmetic runs in float64).
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit, prange

from . import numba_math  # noqa: F401  (chooses numba's threading layer before the first parallel loop)
from .threads import torch_threads


@njit(inline="always")
def _bin(q, bins):
    """Lower bin index and the share of the upper one of position ``q`` (in bin widths), clamped."""
    p = min(max(q, 0.0), np.float64(bins))
    lo = min(np.int64(p), bins - 1)
    return lo, p - lo


# Partial histograms per row, filled round-robin: consecutive distances often fall into the same
# bin, and a single accumulator would chain every add through a store and a reload.
_PARTIALS = 4


@njit(parallel=True, cache=True)
def _histograms(dot, pos, neg, offset, scale, bins, h_pos, h_neg, n_pos):
    nm = dot.shape[1]
    for a in prange(dot.shape[0]):
        lo = np.empty(nm, np.int64)
        frac = np.empty(nm, np.float64)
        for m in range(nm):  # vectorises: no stores into the histograms
            lo[m], frac[m] = _bin(offset + scale * dot[a, m], bins)
        acc = np.zeros((2, _PARTIALS, bins + 1))
        count = 0
        for m in range(nm):
            j, k, f = m % _PARTIALS, lo[m], frac[m]
            if pos[a, m]:
                acc[0, j, k] += 1.0 - f
                acc[0, j, k + 1] += f
                count += 1
            if neg[a, m]:
                acc[1, j, k] += 1.0 - f
                acc[1, j, k + 1] += f
        for k in range(bins + 1):
            h_pos[a, k] = acc[0, :, k].sum()
            h_neg[a, k] = acc[1, :, k].sum()
        n_pos[a] = count


@njit(parallel=True, cache=True)
def _histograms_backward(dot, pos, neg, offset, scale, bins, g_pos, g_neg, grad):
    nm = dot.shape[1]
    for a in prange(dot.shape[0]):
        # d h[lo] / d q = -(1 - frac)' = -1 and d h[lo + 1] / d q = 1, q = offset + scale * dot.
        step_pos = np.empty(bins, grad.dtype)
        step_neg = np.empty(bins, grad.dtype)
        for k in range(bins):
            step_pos[k] = (g_pos[a, k + 1] - g_pos[a, k]) * scale
            step_neg[k] = (g_neg[a, k + 1] - g_neg[a, k]) * scale
        for m in range(nm):
            q = offset + scale * dot[a, m]
            k = min(max(np.int64(q), 0), bins - 1)
            g = grad.dtype.type(0.0)
            if pos[a, m]:
                g += step_pos[k]
            if neg[a, m]:
                g += step_neg[k]
            # The clamp passes the gradient on its closed range (as torch.clamp's backward does).
            grad[a, m] = g if 0.0 <= q <= bins else grad.dtype.type(0.0)


class _SoftHistograms(torch.autograd.Function):
    @staticmethod
    def forward(ctx, dot, pos, neg, offset, scale, bins):
        dot, pos, neg = dot.detach().contiguous(), pos.contiguous(), neg.contiguous()
        h_pos = dot.new_zeros(dot.shape[0], bins + 1)
        h_neg = dot.new_zeros(dot.shape[0], bins + 1)
        n_pos = dot.new_zeros(dot.shape[0])
        with torch_threads():
            _histograms(dot.numpy(), pos.numpy(), neg.numpy(), offset, scale, bins, h_pos.numpy(), h_neg.numpy(),
                        n_pos.numpy())
        ctx.save_for_backward(dot, pos, neg)
        ctx.affine = offset, scale, bins
        ctx.mark_non_differentiable(n_pos)
        return h_pos, h_neg, n_pos

    @staticmethod
    def backward(ctx, g_pos, g_neg, _g_count):
        dot, pos, neg = ctx.saved_tensors
        offset, scale, bins = ctx.affine
        zero = dot.new_zeros(dot.shape[0], bins + 1)
        g_pos, g_neg = (zero if g is None else g.to(dot.dtype).contiguous() for g in (g_pos, g_neg))
        grad = torch.empty_like(dot)
        with torch_threads():
            _histograms_backward(dot.numpy(), pos.numpy(), neg.numpy(), offset, scale, bins, g_pos.numpy(),
                                 g_neg.numpy(), grad.numpy())
        return grad, None, None, None, None, None


def soft_histograms(dot: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor, max_dist: float, bins: int,
                    offset: float = 0.0, scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Triangular-kernel histograms of the positives' and the negatives' distances, one pass.

    The distances are ``offset + scale * dot`` (so that the (A, M) distance matrix is never
    built: pass dot products with the metric's affine map, or distances with the defaults),
    clamped into ``[0, max_dist]``.

    Args:
        dot: (A, M) float32/float64 CPU tensor.
        pos, neg: (A, M) bool masks.
        max_dist: the metric's maximum; the ``bins + 1`` centres are ``0, delta, ..., max_dist``.
    Returns:
        h_pos, h_neg: (A, bins + 1), differentiable with respect to ``dot``;
        n_pos: (A,) the positives' count (no gradient).
    """
    if dot.device.type != "cpu":
        raise ValueError(f"soft_histograms runs on CPU tensors, got {dot.device}")
    if dot.dim() != 2 or pos.shape != dot.shape or neg.shape != dot.shape:
        raise ValueError(f"dot, pos and neg must be (A, M) alike, got {tuple(dot.shape)}, "
                         f"{tuple(pos.shape)}, {tuple(neg.shape)}")
    if pos.dtype != torch.bool or neg.dtype != torch.bool:
        raise ValueError(f"pos and neg must be bool masks, got {pos.dtype}, {neg.dtype}")
    if dot.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dot must be float32 or float64, got {dot.dtype}")
    delta = float(max_dist) / bins
    # In bin widths: q = (offset + scale * dot) / delta.
    return _SoftHistograms.apply(dot, pos, neg, float(offset) / delta, float(scale) / delta, int(bins))

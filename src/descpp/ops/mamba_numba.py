"""Fused inference kernels of the Mamba branch (numba), in the network's own (Bt, L, E) layout.

The autograd path (:mod:`descpp.ops.scan_numba`) scans channel-major (Bt, E, L) copies and runs
the depthwise convolution, SiLU and gating as separate torch ops; at inference those transposed
copies and element-wise passes cost more than the scan itself. Here one kernel reads the
in-projection's output ``xz`` (Bt, L, 2E) in place for the causal depthwise conv + SiLU, and a
second one computes delta = softplus(dt_proj(dt)), scans, adds the ``D`` skip and multiplies by SiLU(z), writing ``y`` ready for the out-
projection. Channels are processed in blocks of ``BLOCK``: the inner loop runs over contiguous
channels (it vectorises) and a block's (S, BLOCK) state stays in L1.

Indices into the arrays are unsigned so that numba's negative-index wraparound does not turn the
vector loads into gathers.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .numba_math import exp_neg, silu, softplus

BLOCK = 128


@njit(inline="always")
def _block(item, nblk, ne):
    """Work item -> (batch, first channel, channel count) of its block."""
    e0 = np.uint64(item % nblk) * np.uint64(BLOCK)
    return item // nblk, e0, min(np.uint64(BLOCK), np.uint64(ne) - e0)


@njit(parallel=True, fastmath=True, cache=True)
def conv_silu(xz, weight, bias, ne):
    """SiLU(causal depthwise conv) of channels ``[0, ne)`` of ``xz``.

    Args: xz (Bt, L, >= ne) float32 C-contiguous; weight (K, ne) (taps first, the last tap at the
    current step); bias (ne,). Returns (Bt, L, ne) float32.
    """
    nb, nl = xz.shape[0], xz.shape[1]
    nk = weight.shape[0]
    out = np.empty((nb, nl, ne), dtype=np.float32)
    nblk = (ne + BLOCK - 1) // BLOCK
    for item in prange(nb * nblk):
        b, e0, width = _block(item, nblk, ne)
        for t in range(nl):
            for w in range(width):
                out[b, t, e0 + w] = bias[e0 + w]
            for j in range(nk):
                src = t - (nk - 1) + j
                if src >= 0:
                    for w in range(width):
                        out[b, t, e0 + w] += weight[j, e0 + w] * xz[b, src, e0 + w]
            for w in range(width):
                out[b, t, e0 + w] = silu(out[b, t, e0 + w])
    return out


@njit(parallel=True, fastmath=True, cache=True)
def scan_gated(u, x_dbl, dt_weight, dt_bias, At, D, xz):
    """``selective_scan(u, softplus(dt_proj(dt)), A, B, C, D) * SiLU(z)``.

    Args: u (Bt, L, E) float32; x_dbl (Bt, L, R + 2S) = x_proj's output [dt | B | C];
    dt_weight (R, E) = dt_proj's weight transposed; dt_bias (E,); At (S, E) = A transposed; D (E,);
    xz (Bt, L, 2E) whose second half is z. All float32, C-contiguous. Returns y (Bt, L, E) float32.
    """
    nb, nl, ne = u.shape
    ns = At.shape[0]
    nr = dt_weight.shape[0]
    b0 = np.uint64(nr)
    c0 = np.uint64(nr + ns)
    y = np.empty((nb, nl, ne), dtype=np.float32)
    nblk = (ne + BLOCK - 1) // BLOCK
    for item in prange(nb * nblk):
        b, e0, width = _block(item, nblk, ne)
        h = np.zeros((ns, BLOCK), dtype=np.float32)
        dt = np.empty(BLOCK, dtype=np.float32)
        du = np.empty(BLOCK, dtype=np.float32)
        acc = np.empty(BLOCK, dtype=np.float32)
        for t in range(nl):
            for w in range(width):
                dt[w] = dt_bias[e0 + w]
            for r in range(nr):
                dr = x_dbl[b, t, np.uint64(r)]
                for w in range(width):
                    dt[w] += dr * dt_weight[r, e0 + w]
            for w in range(width):
                d = softplus(dt[w])
                uu = u[b, t, e0 + w]
                dt[w] = d
                du[w] = d * uu
                acc[w] = D[e0 + w] * uu
            for s in range(ns):
                bs = x_dbl[b, t, b0 + np.uint64(s)]
                cs = x_dbl[b, t, c0 + np.uint64(s)]
                for w in range(width):
                    hv = exp_neg(dt[w] * At[s, e0 + w]) * h[s, w] + du[w] * bs
                    h[s, w] = hv
                    acc[w] += cs * hv
            for w in range(width):
                y[b, t, e0 + w] = acc[w] * silu(xz[b, t, np.uint64(ne) + e0 + w])
    return y

"""Fused kernels of the Mamba branch (numba) and their backward, in the network's own (Bt, L, E)
layout.

The generic path (:mod:`descpp.ops.scan_numba`) scans channel-major (Bt, E, L) copies and runs the
depthwise convolution, SiLU and gating as separate torch ops; those transposed copies and
element-wise passes cost more than the scan itself. Here one kernel reads the in-projection's
output ``xz`` (Bt, L, 2E) in place for the causal depthwise conv + SiLU, and a second one computes
delta = softplus(dt_proj(dt)), scans, adds the ``D`` skip and multiplies by SiLU(z), writing ``y``
ready for the out-projection. Channels are processed in blocks of ``BLOCK``: the inner loop runs
over contiguous channels (it vectorises) and a block's (S, BLOCK) state stays in L1. The backward
kernels recompute the states instead of saving them in the forward pass.

Indices into the arrays are unsigned so that numba's negative-index wraparound does not turn the
vector loads into gathers. The kernels use numpy's error model: under numba's default one every
float division checks for a zero divisor and may raise, which keeps loops with a division (the
sigmoids and softplus of the backward's per-step loops) scalar; no divisor here can be zero
(1 + e >= 1, 2 + v >= 2). The softplus loop alone measured 389 -> 68 us per block and step sweep.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .numba_math import exp_neg, sigmoid, silu, softplus

BLOCK = 128


@njit(inline="always")
def _block(item, nblk, ne):
    """Work item -> (batch, first channel, channel count) of its block."""
    e0 = np.uint64(item % nblk) * np.uint64(BLOCK)
    return item // nblk, e0, min(np.uint64(BLOCK), np.uint64(ne) - e0)


@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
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


@njit(inline="always", fastmath=True)
def _dt_projection(x_dbl, dt_weight, dt_bias, b, t, e0, width, out):
    """out[:width] = dt_proj(dt) of row (b, t) for channels e0 .. e0 + width (before the softplus)."""
    for w in range(width):
        out[w] = dt_bias[e0 + w]
    for r in range(dt_weight.shape[0]):
        dr = x_dbl[b, t, np.uint64(r)]
        for w in range(width):
            out[w] += dr * dt_weight[r, e0 + w]


@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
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
            _dt_projection(x_dbl, dt_weight, dt_bias, b, t, e0, width, dt)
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


BACKWARD_BLOCK = 64  # channels per backward work item (16 and 32 measured slower: shorter vector loops)


@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
def conv_silu_backward(xz, weight, bias, gu):
    """Gradients of :func:`conv_silu` given ``gu`` (Bt, L, E): (gxz (Bt, L, 2E) with zeros in the
    second half, gweight (K, E), gbias (E,))."""
    nb, nl, nx = xz.shape
    nk, ne = weight.shape
    gxz = np.zeros((nb, nl, nx), dtype=np.float32)
    gw = np.zeros((nk, ne), dtype=np.float32)
    gbias = np.zeros(ne, dtype=np.float32)
    nblk = (ne + BACKWARD_BLOCK - 1) // BACKWARD_BLOCK
    for blk in prange(nblk):
        e0 = np.uint64(blk) * np.uint64(BACKWARD_BLOCK)
        width = min(np.uint64(BACKWARD_BLOCK), np.uint64(ne) - e0)
        gpre = np.empty(BACKWARD_BLOCK, dtype=np.float32)
        for b in range(nb):
            for t in range(nl):
                for w in range(width):
                    gpre[w] = bias[e0 + w]
                for j in range(nk):
                    src = t - (nk - 1) + j
                    if src >= 0:
                        for w in range(width):
                            gpre[w] += weight[j, e0 + w] * xz[b, src, e0 + w]
                for w in range(width):  # d silu(p) / dp = s (1 + p (1 - s)), s = sigmoid(p)
                    p = gpre[w]
                    s = sigmoid(p)
                    gpre[w] = gu[b, t, e0 + w] * s * (np.float32(1.0) + p * (np.float32(1.0) - s))
                    gbias[e0 + w] += gpre[w]
                for j in range(nk):
                    src = t - (nk - 1) + j
                    if src >= 0:
                        for w in range(width):
                            gxz[b, src, e0 + w] += weight[j, e0 + w] * gpre[w]
                            gw[j, e0 + w] += xz[b, src, e0 + w] * gpre[w]
    return gxz, gw, gbias


@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
def scan_gated_backward(u, x_dbl, dt_weight, dt_bias, At, D, xz, gy, nwork):
    """Gradients of :func:`scan_gated` given ``gy`` (Bt, L, E), in its argument order:
    (gu, gx_dbl, gdt_weight, gdt_bias, gAt, gD, gxz with zeros in the first half).

    Each work item recomputes the states of its channels into (L + 1, S, BACKWARD_BLOCK) buffers,
    then sweeps back in time. B, C and dt are shared by all channels: each worker sums its
    channels' share of their gradients into its own (Bt, L, R + 2S) partial.
    """
    nb, nl, ne = u.shape
    ns = At.shape[0]
    nr = dt_weight.shape[0]
    nx = nr + 2 * ns
    gu = np.empty((nb, nl, ne), dtype=np.float32)
    gxz = np.zeros((nb, nl, 2 * ne), dtype=np.float32)
    gdw = np.zeros((nr, ne), dtype=np.float32)
    gdb = np.zeros(ne, dtype=np.float32)
    gAt = np.zeros((ns, ne), dtype=np.float32)
    gD = np.zeros(ne, dtype=np.float32)
    nblk = (ne + BACKWARD_BLOCK - 1) // BACKWARD_BLOCK
    nwork = max(1, min(nwork, nblk))
    per = (nblk + nwork - 1) // nwork
    g_part = np.zeros((nwork, nb, nl, nx), dtype=np.float32)
    for wk in prange(nwork):
        _scan_gated_backward_blocks(u, x_dbl, dt_weight, dt_bias, At, D, xz, gy, wk * per,
                                    min(nblk, (wk + 1) * per), gu, gxz, gdw, gdb, gAt, gD, g_part[wk])
    return gu, g_part.sum(axis=0), gdw, gdb, gAt, gD, gxz


@njit(fastmath=True, error_model="numpy", cache=True)
def _scan_gated_backward_blocks(u, x_dbl, dt_weight, dt_bias, At, D, xz, gy, blk0, blk1,
                                gu, gxz, gdw, gdb, gAt, gD, g_x):
    """Backward of channel blocks ``blk0 <= blk < blk1`` (a serial function: compiled inside
    numba's parallel loop the same code does not vectorise)."""
    nb, nl, ne = u.shape
    ns = At.shape[0]
    nr = dt_weight.shape[0]
    W = BACKWARD_BLOCK
    hs = np.zeros((nl + 1, ns, W), dtype=np.float32)  # hs[t + 1] = state after step t
    dec = np.empty((nl, ns, W), dtype=np.float32)
    delta = np.empty((nl, W), dtype=np.float32)
    sig = np.empty((nl, W), dtype=np.float32)          # softplus' = sigmoid of the raw dt
    out = np.empty((nl, W), dtype=np.float32)          # scan output before the gate
    gh = np.empty((ns, W), dtype=np.float32)
    gdelta = np.empty(W, dtype=np.float32)
    go = np.empty(W, dtype=np.float32)
    gut = np.empty(W, dtype=np.float32)
    # this block's parameter gradients, summed over batch and time, written once at the end
    l_gA = np.empty((ns, W), dtype=np.float32)
    l_gdw = np.empty((nr, W), dtype=np.float32)
    l_gD = np.empty(W, dtype=np.float32)
    l_gdb = np.empty(W, dtype=np.float32)
    for blk in range(blk0, blk1):
        e0 = np.uint64(blk) * np.uint64(W)
        width = min(np.uint64(W), np.uint64(ne) - e0)
        l_gA[:] = 0.0
        l_gdw[:] = 0.0
        l_gD[:] = 0.0
        l_gdb[:] = 0.0
        for b in range(nb):
            for t in range(nl):  # recompute delta, decays, states and the scan output
                _dt_projection(x_dbl, dt_weight, dt_bias, b, t, e0, width, gdelta)
                for w in range(width):
                    x = gdelta[w]
                    delta[t, w] = softplus(x)
                    sig[t, w] = sigmoid(x)
                    out[t, w] = D[e0 + w] * u[b, t, e0 + w]
                for s in range(ns):
                    bs = x_dbl[b, t, np.uint64(nr + s)]
                    cs = x_dbl[b, t, np.uint64(nr + ns + s)]
                    for w in range(width):
                        d = delta[t, w]
                        a = exp_neg(d * At[s, e0 + w])
                        dec[t, s, w] = a
                        hv = a * hs[t, s, w] + d * u[b, t, e0 + w] * bs
                        hs[t + 1, s, w] = hv
                        out[t, w] += cs * hv
            gh[:] = 0.0
            for t in range(nl - 1, -1, -1):
                for w in range(width):
                    z = xz[b, t, np.uint64(ne) + e0 + w]
                    sz = sigmoid(z)
                    g = gy[b, t, e0 + w]
                    go[w] = g * z * sz
                    gxz[b, t, np.uint64(ne) + e0 + w] = g * out[t, w] * sz * (np.float32(1.0) + z * (np.float32(1.0) - sz))
                    l_gD[w] += go[w] * u[b, t, e0 + w]
                    gut[w] = go[w] * D[e0 + w]
                    gdelta[w] = np.float32(0.0)
                for s in range(ns):
                    bs = x_dbl[b, t, np.uint64(nr + s)]
                    cs = x_dbl[b, t, np.uint64(nr + ns + s)]
                    gb_acc = np.float32(0.0)
                    gc_acc = np.float32(0.0)
                    for w in range(width):
                        d = delta[t, w]
                        uu = u[b, t, e0 + w]
                        a = dec[t, s, w]
                        hprev = hs[t, s, w]
                        ghs = gh[s, w] + go[w] * cs
                        gc_acc += go[w] * hs[t + 1, s, w]
                        gdelta[w] += ghs * (At[s, e0 + w] * a * hprev + uu * bs)
                        l_gA[s, w] += ghs * d * a * hprev
                        gut[w] += ghs * d * bs
                        gb_acc += ghs * d * uu
                        gh[s, w] = ghs * a
                    g_x[b, t, nr + s] += gb_acc
                    g_x[b, t, nr + ns + s] += gc_acc
                for w in range(width):
                    gu[b, t, e0 + w] = gut[w]
                    graw = gdelta[w] * sig[t, w]
                    gdelta[w] = graw
                    l_gdb[w] += graw
                for r in range(nr):
                    dr = x_dbl[b, t, np.uint64(r)]
                    acc = np.float32(0.0)
                    for w in range(width):
                        l_gdw[r, w] += gdelta[w] * dr
                        acc += gdelta[w] * dt_weight[r, e0 + w]
                    g_x[b, t, r] += acc
        for w in range(width):
            gD[e0 + w] = l_gD[w]
            gdb[e0 + w] = l_gdb[w]
            for s in range(ns):
                gAt[s, e0 + w] = l_gA[s, w]
            for r in range(nr):
                gdw[r, e0 + w] = l_gdw[r, w]

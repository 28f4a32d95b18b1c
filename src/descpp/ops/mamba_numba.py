"""Fused kernels of the Mamba branch (numba) and their backward, in the network's own (Bt, L, E)
layout.

The generic path (:mod:`descpp.ops.scan_numba`) scans channel-major (Bt, E, L) copies and runs the
depthwise convolution, SiLU and gating as separate torch ops; those transposed copies and
element-wise passes cost more than the scan itself. Here one kernel reads the in-projection's
output ``xz`` (Bt, L, 2E) in place for the causal depthwise conv + SiLU, and a second one computes
delta = softplus(dt_proj(dt)), scans, adds the ``D`` skip and multiplies by SiLU(z), writing ``y``
ready for the out-projection. The scan processes channels in blocks of ``BLOCK``: the inner loop
runs over contiguous channels (it vectorises) and a block's (S, BLOCK) state stays in L1; the
convolution works on chunks of whole rows. The scan's backward recomputes the states instead of
saving them in the forward pass.

Indices into the arrays are unsigned so that numba's negative-index wraparound does not turn the
vector loads into gathers. The kernels use numpy's error model: under numba's default one every
float division checks for a zero divisor and may raise, which keeps loops with a division (the
sigmoids and softplus of the backward's per-step loops) scalar; no divisor here can be zero
(1 + e >= 1, 2 + v >= 2).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .numba_math import LOG2E, exp2_neg, prefetch, sigmoid, silu, softplus

BLOCK = 128
BACKWARD_BLOCK = 64  # channels per backward work item (16 and 32 measured slower: shorter vector loops)


@njit(inline="always")
def _block(item, nblk, ne):
    """Work item -> (batch, first channel, channel count) of its block."""
    e0 = np.uint64(item % nblk) * np.uint64(BLOCK)
    return item // nblk, e0, min(np.uint64(BLOCK), np.uint64(ne) - e0)


CONV_ROWS = 64  # time steps per work item of the convolution kernels
PREFETCH_STEPS = 2  # how many time steps ahead the scans prefetch their rows (1, 2 and 4 measured alike)
LINE = 16  # float32 per 64-byte cache line


@njit(inline="always")
def _prefetch_rows(a, b, t, first, width):
    """Prefetch ``a[b, t, first:first + width]``: a hint every cache line's worth of floats, and one
    for the last float (a row need not start on a line, so the span may end in one more line)."""
    for w in range(0, width, LINE):
        prefetch(a, (b, t, first + w))
    prefetch(a, (b, t, first + width - 1))


@njit(inline="always")
def _rows(item, nchunk, nl):
    """Work item -> (batch, first step, end step) of its chunk of time steps."""
    t0 = (item % nchunk) * CONV_ROWS
    return item // nchunk, t0, min(nl, t0 + CONV_ROWS)


@njit(inline="always", fastmath=True)
def _conv_row(xz, weight, bias, b, t, row):
    """row[:E] = the causal depthwise conv of (b, t), before the SiLU (weight (K, E), bias (E,))."""
    nk, ne = weight.shape
    for e in range(ne):
        row[e] = bias[e]
    for j in range(max(0, nk - 1 - t), nk):
        src = xz[b, t - (nk - 1) + j]
        for e in range(ne):
            row[e] += weight[j, e] * src[e]


@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
def conv_silu(xz, weight, bias, ne):
    """SiLU(causal depthwise conv) of channels ``[0, ne)`` of ``xz``.

    Args: xz (Bt, L, >= ne) float32 C-contiguous; weight (K, ne) (taps first, the last tap at the
    current step); bias (ne,). Returns (Bt, L, ne) float32. Work items are chunks of whole rows, so
    each sweeps ``xz`` and the output in order (blocks of channels over all steps would touch every
    4 KB row of ``xz`` once per block).
    """
    nb, nl = xz.shape[0], xz.shape[1]
    out = np.empty((nb, nl, ne), dtype=np.float32)
    nchunk = (nl + CONV_ROWS - 1) // CONV_ROWS
    for item in prange(nb * nchunk):
        b, t0, t1 = _rows(item, nchunk, nl)
        for t in range(t0, t1):
            row = out[b, t]
            _conv_row(xz, weight, bias, b, t, row)
            for e in range(ne):
                row[e] = silu(row[e])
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


@njit(inline="always")
def _log2_decay_rates(At, e0, width):
    """(S, width) copy of A's channels e0 .. e0 + width times log2(e): the decays are 2^(delta a2)."""
    a2 = np.empty((At.shape[0], width), dtype=np.float32)
    for s in range(At.shape[0]):
        for w in range(width):
            a2[s, w] = At[s, e0 + w] * LOG2E
    return a2


@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
def scan_gated(u, x_dbl, dt_weight, dt_bias, At, D, xz):
    """``selective_scan(u, softplus(dt_proj(dt)), A, B, C, D) * SiLU(z)``.

    Args: u (Bt, L, E) float32; x_dbl (Bt, L, R + 2S) = x_proj's output [dt | B | C];
    dt_weight (R, E) = dt_proj's weight transposed; dt_bias (E,); At (S, E) = A transposed; D (E,);
    xz (Bt, L, 2E) whose second half is z. All float32, C-contiguous. Returns y (Bt, L, E) float32.
    """
    nb, nl, ne = u.shape
    y = np.empty((nb, nl, ne), dtype=np.float32)
    nblk = (ne + BLOCK - 1) // BLOCK
    for item in prange(nb * nblk):
        b, e0, width = _block(item, nblk, ne)
        # A full block's loops get a constant trip count: without the remainder loops and their
        # checks, 0.88-0.92x the time (kernels_ab.py, Skylake-SP, L = 1000 / 2000, 1 and 2 threads).
        if width == BLOCK:
            _scan_block(u, x_dbl, dt_weight, dt_bias, At, D, xz, y, b, e0, np.uint64(BLOCK))
        else:
            _scan_block(u, x_dbl, dt_weight, dt_bias, At, D, xz, y, b, e0, width)
    return y


@njit(inline="always", fastmath=True)
def _scan_block(u, x_dbl, dt_weight, dt_bias, At, D, xz, y, b, e0, width):
    """:func:`scan_gated` of batch ``b``'s channels ``e0 .. e0 + width`` into ``y``."""
    nl, ne = u.shape[1], u.shape[2]
    ns = At.shape[0]
    b0 = np.uint64(dt_weight.shape[0])
    c0 = b0 + np.uint64(ns)
    h = np.zeros((ns, BLOCK), dtype=np.float32)
    a2 = _log2_decay_rates(At, e0, width)
    dt = np.empty(BLOCK, dtype=np.float32)
    du = np.empty(BLOCK, dtype=np.float32)
    acc = np.empty(BLOCK, dtype=np.float32)
    for t in range(nl):
        ahead = min(t + PREFETCH_STEPS, nl - 1)
        _prefetch_rows(u, b, ahead, e0, width)
        _prefetch_rows(xz, b, ahead, np.uint64(ne) + e0, width)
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
                hv = exp2_neg(dt[w] * a2[s, w]) * h[s, w] + du[w] * bs
                h[s, w] = hv
                acc[w] += cs * hv
        for w in range(width):
            y[b, t, e0 + w] = acc[w] * silu(xz[b, t, np.uint64(ne) + e0 + w])


@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
def conv_silu_backward(xz, weight, bias, gu, nwork):
    """Gradients of :func:`conv_silu` given ``gu`` (Bt, L, E): (gxz (Bt, L, 2E) with zeros in the
    second half, gweight (K, E), gbias (E,)).

    Two row-major sweeps (see :func:`conv_silu`): the first writes the gradient of the
    pre-activation and each of ``nwork`` workers sums its rows' share of gweight and gbias; the
    second gathers gxz from the taps that read each row.
    """
    nb, nl, nx = xz.shape
    nk, ne = weight.shape
    gpre = np.empty((nb, nl, ne), dtype=np.float32)
    gxz = np.empty((nb, nl, nx), dtype=np.float32)
    nchunk = (nl + CONV_ROWS - 1) // CONV_ROWS
    nitem = nb * nchunk
    nwork = max(1, min(nwork, nitem))
    per = (nitem + nwork - 1) // nwork
    gw_part = np.zeros((nwork, nk, ne), dtype=np.float32)
    gb_part = np.zeros((nwork, ne), dtype=np.float32)
    for wk in prange(nwork):
        gw, gbias = gw_part[wk], gb_part[wk]
        for item in range(wk * per, min(nitem, (wk + 1) * per)):
            b, t0, t1 = _rows(item, nchunk, nl)
            for t in range(t0, t1):
                g = gpre[b, t]
                _conv_row(xz, weight, bias, b, t, g)
                gut = gu[b, t]
                for e in range(ne):  # d silu(p) / dp = s (1 + p (1 - s)), s = sigmoid(p)
                    p = g[e]
                    s = sigmoid(p)
                    g[e] = gut[e] * s * (np.float32(1.0) + p * (np.float32(1.0) - s))
                    gbias[e] += g[e]
                for j in range(max(0, nk - 1 - t), nk):
                    src = xz[b, t - (nk - 1) + j]
                    for e in range(ne):
                        gw[j, e] += src[e] * g[e]
    for item in prange(nitem):
        b, t0, t1 = _rows(item, nchunk, nl)
        for t in range(t0, t1):  # row t feeds steps t .. t + K - 1 through taps K - 1 .. 0
            row = gxz[b, t]
            for e in range(nx):
                row[e] = np.float32(0.0)
            for j in range(max(0, t + nk - nl), nk):
                g = gpre[b, t + (nk - 1) - j]
                for e in range(ne):
                    row[e] += weight[j, e] * g[e]
    return gxz, gw_part.sum(axis=0), gb_part.sum(axis=0)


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
    nl, ne = u.shape[1], u.shape[2]
    ns = At.shape[0]
    nr = dt_weight.shape[0]
    W = BACKWARD_BLOCK
    work = (
        np.zeros((nl + 1, ns, W), dtype=np.float32),  # hs[t + 1] = state after step t
        np.empty((nl, ns, W), dtype=np.float32),      # decays
        np.empty((nl, W), dtype=np.float32),          # delta
        np.empty((nl, W), dtype=np.float32),          # softplus' = sigmoid of the raw dt
        np.empty((nl, W), dtype=np.float32),          # scan output before the gate
        np.empty((ns, W), dtype=np.float32),          # state gradient
        np.empty(W, dtype=np.float32),                # delta gradient
        np.empty(W, dtype=np.float32),                # output gradient before the gate
        np.empty(W, dtype=np.float32),                # u gradient of step t
        np.empty(W, dtype=np.float32),                # sigmoid(z) of step t
        # this block's parameter gradients, summed over batch and time, written once at the end
        np.empty((ns, W), dtype=np.float32),
        np.empty((nr, W), dtype=np.float32),
        np.empty(W, dtype=np.float32),
        np.empty(W, dtype=np.float32),
    )
    for blk in range(blk0, blk1):
        e0 = np.uint64(blk) * np.uint64(W)
        width = min(np.uint64(W), np.uint64(ne) - e0)
        if width == W:  # constant trip counts, as in scan_gated
            _backward_block(u, x_dbl, dt_weight, dt_bias, At, D, xz, gy, gu, gxz, gdw, gdb, gAt, gD, g_x,
                            e0, np.uint64(W), work)
        else:
            _backward_block(u, x_dbl, dt_weight, dt_bias, At, D, xz, gy, gu, gxz, gdw, gdb, gAt, gD, g_x,
                            e0, width, work)


@njit(inline="always", fastmath=True)
def _backward_block(u, x_dbl, dt_weight, dt_bias, At, D, xz, gy, gu, gxz, gdw, gdb, gAt, gD, g_x,
                    e0, width, work):
    """The backward of channels ``e0 .. e0 + width`` (every batch), with the buffers ``work``."""
    hs, dec, delta, sig, out, gh, gdelta, go, gut, sz, l_gA, l_gdw, l_gD, l_gdb = work
    nb, nl, ne = u.shape
    ns = At.shape[0]
    nr = dt_weight.shape[0]
    l_gA[:] = 0.0
    l_gdw[:] = 0.0
    l_gD[:] = 0.0
    l_gdb[:] = 0.0
    a2 = _log2_decay_rates(At, e0, width)
    for b in range(nb):
        for t in range(nl):  # recompute delta, decays, states and the scan output
            _prefetch_rows(u, b, min(t + PREFETCH_STEPS, nl - 1), e0, width)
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
                    a = exp2_neg(d * a2[s, w])
                    dec[t, s, w] = a
                    hv = a * hs[t, s, w] + d * u[b, t, e0 + w] * bs
                    hs[t + 1, s, w] = hv
                    out[t, w] += cs * hv
        gh[:] = 0.0
        for t in range(nl - 1, -1, -1):
            back = max(t - PREFETCH_STEPS, 0)
            _prefetch_rows(u, b, back, e0, width)
            _prefetch_rows(gy, b, back, e0, width)
            _prefetch_rows(gu, b, back, e0, width)
            _prefetch_rows(xz, b, back, np.uint64(ne) + e0, width)
            _prefetch_rows(gxz, b, back, np.uint64(ne) + e0, width)
            # the gate's gradients in loops of few arrays each: one loop writing five arrays does
            # not vectorise
            zt, gyt, gzt = xz[b, t, ne:], gy[b, t], gxz[b, t, ne:]
            for w in range(width):
                sz[w] = sigmoid(zt[e0 + w])
            for w in range(width):
                z = zt[e0 + w]
                gzt[e0 + w] = gyt[e0 + w] * out[t, w] * sz[w] * (np.float32(1.0) + z * (np.float32(1.0) - sz[w]))
            for w in range(width):
                go[w] = gyt[e0 + w] * zt[e0 + w] * sz[w]
            for w in range(width):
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

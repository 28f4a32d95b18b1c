"""Compiled CPU selective scan (numba) with a hand-written backward.

Layout: ``u``, ``dt`` are (Bt, E, L) contiguous float32 (one channel's sequence is contiguous),
``A`` (E, S), ``B``, ``C`` (Bt, L, S), ``D`` (E,). One work item is one (batch, channel) pair; its
16-wide state lives in registers and the loop over states vectorises (S = 16 fills an AVX-512 lane).
The backward recomputes the states of one channel into a small (L, S) buffer instead of storing
(Bt, E, L, S) states in the forward pass. numpy's error model, as in :mod:`descpp.ops.mamba_numba`
(numba's default checks every division for a zero divisor, which keeps such loops scalar).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .numba_math import exp_neg


@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
def scan_forward(u, dt, A, B, C, D):
    nb, ne, nl = u.shape
    ns = A.shape[1]
    y = np.empty_like(u)
    for item in prange(nb * ne):
        b = item // ne
        e = item % ne
        h = np.zeros(ns, dtype=np.float32)
        a_row = A[e]
        d_e = D[e]
        for t in range(nl):
            dte = dt[b, e, t]
            ute = u[b, e, t]
            acc = np.float32(0.0)
            for s in range(ns):
                h[s] = exp_neg(dte * a_row[s]) * h[s] + dte * B[b, t, s] * ute
                acc += C[b, t, s] * h[s]
            y[b, e, t] = acc + d_e * ute
    return y


@njit(fastmath=True, error_model="numpy", cache=True)
def _backward_channels(u, dt, A, B, C, D, gy, b, e0, e1, gu, gdt, gA, gD, gb, gc):
    """Backward of channels ``e0 <= e < e1`` of batch ``b``; adds into ``gb``/``gc`` (L, S).

    A plain (serial) function: compiled inside numba's parallel loop the same code does not
    vectorise and runs ~4x slower.
    """
    nl = u.shape[2]
    ns = A.shape[1]
    # hs[t + 1] is the state after step t (hs[0] = 0, so step 0 needs no branch); decay[t] is
    # exp(dt_t * A), kept from the recomputation so that the backward sweep needs no exp.
    hs = np.zeros((nl + 1, ns), dtype=np.float32)
    decay = np.empty((nl, ns), dtype=np.float32)
    gh = np.empty(ns, dtype=np.float32)
    ga = np.empty(ns, dtype=np.float32)
    for e in range(e0, e1):
        d_e = D[e]
        for t in range(nl):
            dte = dt[b, e, t]
            ute = u[b, e, t]
            for s in range(ns):
                dec = exp_neg(dte * A[e, s])
                decay[t, s] = dec
                hs[t + 1, s] = dec * hs[t, s] + dte * B[b, t, s] * ute
        for s in range(ns):
            gh[s] = 0.0
            ga[s] = 0.0
        gd = np.float32(0.0)
        for t in range(nl - 1, -1, -1):
            dte = dt[b, e, t]
            ute = u[b, e, t]
            g = gy[b, e, t]
            gd += g * ute
            gu_t = g * d_e
            gdt_t = np.float32(0.0)
            for s in range(ns):
                gc[t, s] += g * hs[t + 1, s]
                ghs = gh[s] + g * C[b, t, s]
                dec = decay[t, s]
                gdt_t += ghs * (A[e, s] * dec * hs[t, s] + B[b, t, s] * ute)
                ga[s] += ghs * dte * dec * hs[t, s]
                gb[t, s] += ghs * dte * ute
                gu_t += ghs * dte * B[b, t, s]
                gh[s] = ghs * dec
            gu[b, e, t] = gu_t
            gdt[b, e, t] = gdt_t
        gD[b, e] = gd
        for s in range(ns):
            gA[b, e, s] = ga[s]


@njit(parallel=True, cache=True)
def scan_backward(u, dt, A, B, C, D, gy, nwork):
    nb, ne, nl = u.shape
    ns = A.shape[1]
    gu = np.empty_like(u)
    gdt = np.empty_like(u)
    gA = np.zeros((nb, ne, ns), dtype=np.float32)
    gD = np.zeros((nb, ne), dtype=np.float32)
    # B and C are shared by all channels: each worker accumulates its own partial sums.
    nwork = max(1, min(nwork, ne))
    gB_part = np.zeros((nwork, nb, nl, ns), dtype=np.float32)
    gC_part = np.zeros((nwork, nb, nl, ns), dtype=np.float32)
    per = (ne + nwork - 1) // nwork
    for w in prange(nwork):
        for b in range(nb):
            _backward_channels(u, dt, A, B, C, D, gy, b, w * per, min(ne, (w + 1) * per), gu, gdt, gA, gD,
                               gB_part[w, b], gC_part[w, b])
    return gu, gdt, gA.sum(axis=0), gB_part.sum(axis=0), gC_part.sum(axis=0), gD.sum(axis=0)

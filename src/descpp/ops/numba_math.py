"""Vectorisable float32 math for the numba kernels (numba's ``np.exp`` calls a scalar libm routine
without Intel's SVML, so loops that use it do not vectorise), and numba's threading layer.

Every descpp numba kernel imports this module, so the threading layer is chosen here, before any
parallel kernel runs: OpenMP first. Numba's default prefers TBB where it is installed (Debian's
OpenCV pulls it in), and TBB workers beside torch's OpenMP threads measured no faster on 2 threads
than on 1 (the scan at N = 2000: 13.3 ms with 2 TBB threads, 14.5 ms on 1 thread, 7.3 ms with 2
OpenMP threads; torch's matmuls slowed down too). ``NUMBA_THREADING_LAYER`` or
``NUMBA_THREADING_LAYER_PRIORITY`` in the environment still decide.
"""
from __future__ import annotations

import os

import numba
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

if not {"NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY"} & set(os.environ):
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

_LOG2E = np.float32(1.4426950408889634)
_LN2_HI = np.float32(0.693359375)
_LN2_LO = np.float32(-2.12194440e-4)


@intrinsic
def _int_as_float(typingctx, i):
    """Reinterpret int32 bits as float32 (an LLVM bitcast, so the loop stays vectorisable)."""
    sig = types.float32(types.int32)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.FloatType())

    return sig, codegen


@njit(inline="always", fastmath=True)
def exp_neg(x):
    """exp(x) for float32 x <= 0 (Cephes-style: 2^n * p(r), |r| <= ln2/2); 0 below -87."""
    x = max(x, np.float32(-87.0))
    n = np.floor(x * _LOG2E + np.float32(0.5))
    r = x - n * _LN2_HI - n * _LN2_LO
    p = np.float32(1.9875691500e-4)
    p = p * r + np.float32(1.3981999507e-3)
    p = p * r + np.float32(8.3334519073e-3)
    p = p * r + np.float32(4.1665795894e-2)
    p = p * r + np.float32(1.6666665459e-1)
    p = p * r + np.float32(5.0000001201e-1)
    p = p * r * r + r + np.float32(1.0)
    # 2^n via the exponent bits: n in [-126, 0] here.
    bits = np.int32(n + np.float32(127.0)) << 23
    return p * _int_as_float(bits)


@njit(inline="always", fastmath=True)
def sigmoid(x):
    """1 / (1 + exp(-x)), float32, through :func:`exp_neg` of -|x| (no overflow for either sign)."""
    e = exp_neg(-abs(x))
    r = np.float32(1.0) / (np.float32(1.0) + e)
    return r if x >= np.float32(0.0) else e * r


@njit(inline="always", fastmath=True)
def silu(x):
    """x * sigmoid(x), float32."""
    return x * sigmoid(x)


@njit(inline="always", fastmath=True)
def softplus(x):
    """log(1 + exp(x)), float32: max(x, 0) + log1p(exp(-|x|)), the log1p by its atanh series
    (argument v / (2 + v) <= 1/3, seven terms: below float32 rounding)."""
    v = exp_neg(-abs(x))
    r = v / (np.float32(2.0) + v)
    r2 = r * r
    p = np.float32(1.0 / 13.0)
    p = p * r2 + np.float32(1.0 / 11.0)
    p = p * r2 + np.float32(1.0 / 9.0)
    p = p * r2 + np.float32(1.0 / 7.0)
    p = p * r2 + np.float32(1.0 / 5.0)
    p = p * r2 + np.float32(1.0 / 3.0)
    p = p * r2 + np.float32(1.0)
    return max(x, np.float32(0.0)) + np.float32(2.0) * r * p

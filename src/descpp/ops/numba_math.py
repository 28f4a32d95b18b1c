"""Low-level helpers for the numba kernels: vectorisable float32 math (numba's ``np.exp`` calls a
scalar libm routine without Intel's SVML, so loops that use it do not vectorise), a prefetch hint,
and how numba compiles them (threading layer, vector width).

Every descpp numba kernel imports this module, so both choices are made here, before any kernel
compiles. They are numba's process-wide settings, and an environment that names them still decides:

- Threading layer: OpenMP first (``NUMBA_THREADING_LAYER`` or ``NUMBA_THREADING_LAYER_PRIORITY``
  override). Numba's default prefers TBB where it is installed (Debian's OpenCV pulls it in), and TBB
  workers beside torch's OpenMP threads compete with them for the cores: the scan gained nothing
  from a second thread and torch's matmuls slowed down (docs/runtime.md).
- Vector width: on CPUs with AVX-512, 512-bit vectors (``NUMBA_CPU_NAME`` or ``NUMBA_CPU_FEATURES``
  override). LLVM's tuning for Intel's AVX-512 server cores prefers 256-bit vectors; numba follows
  it unless the feature string says ``-prefer-256-bit``. The scan's state loop is bound by the
  exponential's arithmetic, so twice the lanes pay there (``benchmarks/vector_width_ab.py``
  measures it; docs/runtime.md has the figures).
  It has no effect where numba compiled something before descpp was imported.
"""
from __future__ import annotations

import os

import numba
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.core.codegen import get_host_cpu_features
from numba.extending import intrinsic

if not {"NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY"} & set(os.environ):
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
if not {"NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES"} & set(os.environ):
    _features = get_host_cpu_features()
    if "+avx512f" in _features.split(","):
        numba.config.CPU_FEATURES = _features + ",-prefer-256-bit"

LOG2E = np.float32(1.4426950408889634)
# 2^f on [-1, 0], degree 5 with p(0) = 1 exactly (relative minimax by Lawson's reweighted least
# squares): relative error 8.4e-8, 2.3e-7 when evaluated in float32. Degree 6 buys little accuracy in
# float32 for one more FMA in the scan's hottest loop.
_P0, _P1, _P2 = np.float32(1.0), np.float32(0.6931437253952026), np.float32(0.2401801496744156)
_P3, _P4, _P5 = np.float32(0.0552973598241806), np.float32(0.00920579768717289), np.float32(0.0009449035860598087)


@intrinsic
def _int_as_float(typingctx, i):
    """Reinterpret int32 bits as float32 (an LLVM bitcast, so the loop stays vectorisable)."""
    sig = types.float32(types.int32)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.FloatType())

    return sig, codegen


@intrinsic
def prefetch(typingctx, ary, index):
    """Hint that ``ary[index]`` will be read soon (``index`` a tuple with one integer per axis; it
    must lie inside the array). An LLVM ``llvm.prefetch`` into all cache levels, which does not
    fault and costs one instruction.

    The kernels step through time in rows 2-4 KB apart (one 4 KB page per row of ``xz``), a stride
    the CPU's own prefetchers do not follow, and each time step's work is too long for out-of-order
    execution to issue the next step's loads early: the scan forward waited on memory for ~20 % of
    its time (Skylake-SP, L = 1000, E = 512, 1 thread).
    """
    if not isinstance(ary, types.Array) or not isinstance(index, types.BaseTuple) or len(index) != ary.ndim:
        return None
    sig = types.void(ary, index)

    def codegen(context, builder, signature, args):
        aryty, indty = signature.args
        array = context.make_array(aryty)(context, builder, args[0])
        inds = [context.cast(builder, builder.extract_value(args[1], i), indty[i], types.intp)
                for i in range(aryty.ndim)]
        ptr = cgutils.get_item_pointer(context, builder, aryty, array, inds)
        i32, i8p = ir.IntType(32), ir.IntType(8).as_pointer()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0")
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])  # read, keep in all levels, data
        return context.get_dummy_value()

    return sig, codegen


@njit(inline="always", fastmath=True)
def exp2_neg(y):
    """2^y for float32 y <= 0: 2^n * p(y - n) with n = trunc(y), so y - n is in (-1, 0]; 2^-126
    below -126 (p(0) = 1 keeps that normal).

    Taking base 2 saves the range reduction's multiply-add of exp (Cody-Waite's ln 2 split); callers
    that scale by log2(e) outside their loops (the scans' A) pay nothing for the change of base.
    Truncation is one conversion where rounding to nearest took a round and a conversion.
    """
    y = max(y, np.float32(-126.0))
    n = np.int32(y)
    f = y - np.float32(n)
    p = _P5 * f + _P4
    p = p * f + _P3
    p = p * f + _P2
    p = p * f + _P1
    p = p * f + _P0
    # 2^n via the exponent bits: n in [-126, 0] here.
    return p * _int_as_float((n + np.int32(127)) << 23)


@njit(inline="always", fastmath=True)
def exp_neg(x):
    """exp(x) for float32 x <= 0, as :func:`exp2_neg` of x log2(e). Rounding x log2(e) adds up to
    |x| 2^-24 relative error (5e-6 at x = -87), as much as rounding x itself would cost."""
    return exp2_neg(x * LOG2E)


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

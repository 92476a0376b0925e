"""Vectorisable elementary functions for the batch-major kernels.

A loop over a batch only becomes SIMD code if its body makes no calls: libm's `tanh` is a call
(~15 ns, scalar), so the batch-major MLP uses this `vtanh` instead -- pure arithmetic that LLVM
vectorises (~2.7 ns per element here), within 3 ulp of libm (tests/test_fast.py).  Kernels that
use it must be compiled with `error_model="numpy"` (no zero-division checks, which are calls).

tanh(x) = -expm1(-2|x|) / (2 + expm1(-2|x|)) with the sign of x; expm1 by range reduction
t = n ln2 + r, |r| <= ln2 / 2, a degree-13 Taylor polynomial for expm1(r) and 2^n built from
its exponent bits, so there is no cancellation near 0 and no overflow (|x| is capped at 20,
where tanh is 1 to double precision).  NaN stays NaN.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01
LN2_LO = 1.90821492927058770002e-10


@intrinsic
def _bits_as_f64(typingctx, x):
    """Reinterpret an int64 as the float64 with the same bits (IEEE 754)."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return sig, codegen


@njit(inline="always", error_model="numpy")
def expm1_neg(t):
    """expm1(t) for t in [-40, 0]."""
    n = np.int64(t * LOG2E - 0.5)  # nearest integer (t <= 0)
    fn = np.float64(n)
    r = (t - fn * LN2_HI) - fn * LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r * r + r  # expm1(r)
    scale = _bits_as_f64((n + 1023) << 52)  # 2^n
    return scale * p + (scale - 1.0)


@njit(inline="always", error_model="numpy")
def vtanh(x):
    ax = abs(x)
    ax = 20.0 if ax > 20.0 else ax  # NaN fails the test and stays NaN
    e = expm1_neg(-2.0 * ax)
    t = -e / (2.0 + e)
    return t if x >= 0.0 else -t

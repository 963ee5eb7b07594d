"""Branch-free elementwise math shared by the numpy path and the compiled kernels.

:func:`log1p` is written with + − × ÷, integer shifts and masks on the float's bits
(:func:`float_bits`, :func:`bits_float`), and selects by arithmetic, so numba's loops
inline and vectorise it (libm's log1p is a call LLVM cannot vectorise), and numpy and
numba evaluate the same operations and agree bit for bit. :func:`register` gives the
two bit casts their numba implementations (an LLVM bitcast); :func:`sync_env.kernels.load`
calls it before compiling anything.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_SQRT_HALF_OFFSET = 0x3FF00000 - 0x3FE6A09E  # moves the mantissa split from 1 to √½ (high word)
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
# fdlibm's minimax coefficients of (log(1+f) − f + f²/2)/s, s = f/(2+f) (e_log.c)
_LG1, _LG2, _LG3 = 6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01
_LG4, _LG5, _LG6 = 2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01
_DBL_MAX = 1.7976931348623157e308


def float_bits(x):  # type: ignore[no-untyped-def]
    """The IEEE-754 bits of float64 ``x`` as int64 (scalar or array; an LLVM bitcast
    once :func:`register` has run)."""
    return np.asarray(x, dtype=np.float64).view(np.int64)


def bits_float(i):  # type: ignore[no-untyped-def]
    """The float64 whose IEEE-754 bits are int64 ``i`` (inverse of :func:`float_bits`)."""
    return np.asarray(i, dtype=np.int64).view(np.float64)


def log1p(x):  # type: ignore[no-untyped-def]
    """log(1 + x) for x ≥ 0, elementwise, without branches or libm calls.

    fdlibm's log1p (its reduction u = 1 + x = 2^k (1 + f), √½ ≤ 1 + f < √2, the
    rounding error of 1 + x carried as c = (x − (u − 1))/u, and its minimax polynomial),
    with fdlibm's special cases replaced by arithmetic valid on the whole domain.
    Accuracy against numpy's log1p (tests/test_fastmath.py checks it with hypothesis):
    at most 1 ulp of the result (relative error ≤ 2.3e-16) on x in [0, 1.8e308]. +inf
    gives +inf and NaN gives NaN; negative x is outside the domain (not checked).
    """
    z = np.minimum(x, _DBL_MAX)  # keeps u finite; +inf is put back at the end
    u = 1.0 + z
    c = (z - (u - 1.0)) / u  # the rounding error of 1 + z, relative to u
    bits = float_bits(u)
    hu = (bits >> 32) + _SQRT_HALF_OFFSET
    k = (hu >> 20) - 0x3FF
    hu = (hu & 0x000FFFFF) + 0x3FE6A09E
    f = bits_float((hu << 32) | (bits & 0xFFFFFFFF)) - 1.0  # 1 + f in [√½, √2)
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z2 = s * s
    w = z2 * z2
    r = z2 * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7))) + w * (_LG2 + w * (_LG4 + w * _LG6))
    dk = 1.0 * k
    value = s * (hfsq + r) + (dk * _LN2_LO + c) - hfsq + f + dk * _LN2_HI
    # +inf for x = +inf (x − DBL_MAX is +inf there and ≤ 0 ≤ value elsewhere)
    return np.maximum(value, x - _DBL_MAX)


def register() -> None:
    """numba implementations of :func:`float_bits` and :func:`bits_float` (bitcasts
    of scalars), and :func:`log1p` as a jitable function. Needs numba."""
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic, overload, register_jitable

    @intrinsic
    def _f2i(typingctx: Any, x: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.IntType(64))

        return types.int64(types.float64), codegen

    @intrinsic
    def _i2f(typingctx: Any, i: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.DoubleType())

        return types.float64(types.int64), codegen

    @overload(float_bits)
    def _float_bits(x):  # type: ignore[no-untyped-def]  # numba compares parameters with the lambda's
        if isinstance(x, types.Float):
            return lambda x: _f2i(np.float64(x))
        return None

    @overload(bits_float)
    def _bits_float(i):  # type: ignore[no-untyped-def]
        if isinstance(i, types.Integer):
            return lambda i: _i2f(np.int64(i))
        return None

    register_jitable(error_model="numpy")(log1p)


__all__ = ["bits_float", "float_bits", "log1p", "register"]

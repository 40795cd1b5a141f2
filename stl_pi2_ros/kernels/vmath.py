"""``exp``, ``log`` and ``expm1`` that the compiler can put in vector registers.

The PPC law evaluates, per rollout step, about eight ``exp`` and ``log`` of its smooth minima
and five ``expm1`` of its transforms ``S``. libm's functions are calls, so LLVM cannot
vectorise the loops over the rollouts that contain them, and in the fused rollout they were
half of the time (measured: a batch without them took half as long). These versions are
straight-line arithmetic (selects instead of branches, no calls), which inline into those
loops and run in AVX2 lanes beside the divisions and square roots.

Accuracy, against libm (``test/test_vmath.py``, on sampled ranges, on any float by hypothesis,
and on the special values): ``exp`` and ``log`` within 1 ulp, ``expm1`` within 1 ulp for
``|x| < ln2/2`` and 2 ulp beyond (where ``r = x - k ln2`` is rounded to the spacing of ``x``
and ``2^k`` scales that error; fdlibm keeps a correction term for it, which this version
leaves out); NaN, ``±inf``, ``±0`` and subnormals as libm. They are not bit-identical to libm,
which is why a training since they came in gives other last bits than before (docs/performance.md,
CHANGELOG.md). They need hardware fused multiply-adds to be fast (every x86-64 CPU with AVX2, every
ARM64); without, ``llvm.fma`` becomes a call.

Algorithms (the classic ones, written without branches):

* ``exp``: ``x = k ln2 + r`` with ``|r| <= ln2/2`` (Cody and Waite's two-part ``ln2``, the
  round-to-nearest ``k`` read off the bits of ``x log2(e) + 1.5 * 2^52``), ``e^r`` by its
  Taylor polynomial of degree 13 (truncation < 5e-18), ``2^k`` built in the exponent bits, as
  two factors so that results near the overflow and in the subnormal range come out right.
* ``expm1``: the same reduction, ``e^r - 1 = r + r^2 q(r)`` (degree 14), then
  ``e^x - 1 = 2^k (e^r - 1) + (2^k - 1)`` in one fused multiply-add, so that small ``x``
  keep their relative accuracy.
* ``log``: ``x = 2^e m`` with ``m`` in ``[sqrt(2)/2, sqrt(2))`` from the bits, then fdlibm's
  ``e_log.c`` kernel (``s = f/(2+f)``, its minimax polynomial in ``s^2``; Sun Microsystems,
  1993).
"""

from __future__ import annotations

import math

from .jit import as_float64, as_int64, fma, kernel

LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01    # ln 2 to 32 bits: k * LN2_HI is exact for |k| < 2^20
LN2_LO = 1.90821492927058770002e-10    # ln 2 - LN2_HI
SHIFT = 6755399441055744.0             # 1.5 * 2^52: x + SHIFT rounds x to an integer
SHIFT_BITS = 0x4338000000000000        # its bits
EXP_BIAS = 1023
MANTISSA = 0x000FFFFFFFFFFFFF
ONE_BITS = 0x3FF0000000000000
TWO54 = 18014398509481984.0
TINY = 2.2250738585072014e-308         # the smallest normal float64
SQRT2 = 1.4142135623730951
INF = math.inf

# fdlibm e_log.c
LG1 = 6.666666666666735130e-01
LG2 = 3.999999999940941908e-01
LG3 = 2.857142874366239149e-01
LG4 = 2.222219843214978396e-01
LG5 = 1.818357216161805012e-01
LG6 = 1.531383769920937332e-01
LG7 = 1.479819860511658591e-01


def _inverse_factorials(hi: int, lo: int) -> tuple:
    """``1/hi!, 1/(hi-1)!, ..., 1/lo!``: Taylor coefficients, highest degree first (Horner)."""
    return tuple(1.0 / math.factorial(k) for k in range(hi, lo - 1, -1))


EXP_POLY = _inverse_factorials(13, 0)      # e^r, truncated after r^13 (< 5e-18 on |r| <= ln2/2)
EXPM1_POLY = _inverse_factorials(14, 2)    # (e^r - 1 - r) / r^2, after r^12


@kernel(inline="always")
def _horner(coeffs, r):
    """``coeffs[0] r^d + ... + coeffs[d]`` by Horner's rule, one rounding per fused step."""
    p = coeffs[0]
    for i in range(1, len(coeffs)):
        p = fma(p, r, coeffs[i])
    return p


@kernel(inline="always")
def _pow2(k):
    """``2^k`` for an integer ``k`` in ``[-1022, 1023]``, from its exponent bits."""
    return as_float64((k + EXP_BIAS) << 52)


@kernel(inline="always")
def _reduce(x):
    """The integer ``k`` nearest ``x / ln2`` and ``r = x - k ln2``, ``|r| <= ln2 / 2``."""
    t = fma(x, LOG2E, SHIFT)
    kf = t - SHIFT
    ki = as_int64(t) - SHIFT_BITS
    r = fma(-kf, LN2_HI, x)             # exact: kf * LN2_HI has no more than 53 bits
    r = fma(-kf, LN2_LO, r)
    return ki, r


@kernel(inline="always")
def vexp(x):
    """``e^x`` (within 1 ulp of libm's ``exp``)."""
    xc = x if x > -746.0 else -746.0    # beyond these the result is 0 or inf anyway
    xc = xc if xc < 710.0 else 710.0
    ki, r = _reduce(xc)
    p = _horner(EXP_POLY, r)            # sum of r^k / k!, k = 0..13
    k1 = ki >> 1                        # 2^k as two factors, each a normal number
    y = p * _pow2(k1) * _pow2(ki - k1)
    return x if x != x else y


@kernel(inline="always")
def vexpm1(x):
    """``e^x - 1`` (within 1 ulp of libm's ``expm1`` for ``|x| < ln2/2``, tiny ``x`` included;
    2 ulp beyond).
    """
    xc = x if x > -40.0 else -40.0      # below, e^x - 1 rounds to -1
    xc = xc if xc < 710.0 else 710.0
    ki, r = _reduce(xc)
    q = _horner(EXPM1_POLY, r)          # sum of r^k / (k+2)!, k = 0..12
    em = fma(r * r, q, r)               # e^r - 1
    big = ki > 1000                     # 2^k would overflow: scale by 2^100 at the end
    ka = ki - 100 if big else ki
    s = _pow2(ka)
    y = fma(s, em, s - 1.0)             # 2^k (e^r - 1) + (2^k - 1), exact for k = 0
    y = y * 1.2676506002282294e30 if big else y      # 2^100
    return x if (x != x or x == 0.0) else y


@kernel(inline="always")
def vlog(x):
    """Natural logarithm (within 1 ulp of libm's ``log``)."""
    sub = x < TINY                      # subnormal (or <= 0): scale into the normal range
    xs = x * TWO54 if sub else x
    bits = as_int64(xs)
    e = (bits >> 52) - EXP_BIAS - (54 if sub else 0)
    m = as_float64((bits & MANTISSA) | ONE_BITS)      # in [1, 2)
    big = m > SQRT2
    m = m * 0.5 if big else m
    e = e + 1 if big else e
    dk = as_float64(e + SHIFT_BITS) - SHIFT           # e as a float, exactly
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (LG2 + w * (LG4 + w * LG6))
    t2 = z * (LG1 + w * (LG3 + w * (LG5 + w * LG7)))
    R = t2 + t1
    hfsq = 0.5 * f * f
    y = dk * LN2_HI - ((hfsq - (s * (hfsq + R) + dk * LN2_LO)) - f)
    y = -INF if x == 0.0 else y
    y = math.nan if x < 0.0 else y
    y = x if (x != x or x == INF) else y
    return y


@kernel
def exp_array(x, out):
    """``out[i] = vexp(x[i])`` (1-D), for tests and numpy callers."""
    for i in range(x.shape[0]):
        out[i] = vexp(x[i])


@kernel
def expm1_array(x, out):
    """``out[i] = vexpm1(x[i])`` (1-D)."""
    for i in range(x.shape[0]):
        out[i] = vexpm1(x[i])


@kernel
def log_array(x, out):
    """``out[i] = vlog(x[i])`` (1-D)."""
    for i in range(x.shape[0]):
        out[i] = vlog(x[i])

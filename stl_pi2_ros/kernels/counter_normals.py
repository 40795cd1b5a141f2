r"""Standard normals from a counter-based stream: a SplitMix64 hash of ``(key, index)``, ziggurat.

numpy's ``Generator.standard_normal`` (PCG64 and its ziggurat) costs about 13 ns a normal here;
one replanning cycle of the three robots draws 900,000 of them (3 iterations x 50 samples x
995 steps x 6 inputs), a quarter of the cycle's 50 ms budget (issue #17, ``bench_replan.py``).
``CounterNormals`` draws the same distribution in a compiled loop at a few ns a normal, and
makes normal ``i`` of a stream a pure function of ``(key, i)``: no state but a counter, so a
stream can be cut anywhere (any ``out`` shape, any number of calls) and gives the same
numbers, and nothing depends on threads or on when a call runs.

The raw 64-bit words are SplitMix64's output function applied to ``key + c * GAMMA`` (Steele,
Lea and Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014; with sequential
counters ``c`` this *is* the SplitMix64 generator, which passes BigCrush):

.. math:: z = key + c\,\gamma;\quad z \leftarrow (z \oplus z \gg 30)\,m_1;\quad
          z \leftarrow (z \oplus z \gg 27)\,m_2;\quad z \oplus z \gg 31

Normal ``i`` uses the word of counter ``c = i`` for its first try, the fast path of the
ziggurat (Marsaglia and Tsang, "The ziggurat method for generating random variables", J. Stat.
Softw. 5(8), 2000; 256 layers, 52-bit mantissa, the layout of numpy's own): 8 bits pick the
layer, 1 the sign, 52 the abscissa, accepted at once with probability 0.988. A rejected try
draws its further words from a second stream, key ``key2 = splitmix(key ^ KEY2)``, counters
``i * 2^20 + j`` (``j`` = 0, 1, ...: at most 2^20 words a normal, a bound that a rejection
chance below 1/2 a try makes unreachable); the wedge test and the tail (``r = 3.654...``,
Marsaglia's exponential method) use ``vmath``'s ``exp`` and ``log``, so the numbers do not
depend on the libm. Uniform doubles are ``(word >> 11) * 2^-53`` in ``[0, 1)``.

The tables are computed once, at import, with ``math`` (the recipe of Marsaglia and Tsang);
``test_counter_normals`` checks them against their defining equal-area property, the kernel
against a plain-Python transcription of the same algorithm to the bit, and the numbers against
the normal distribution (moments, Kolmogorov-Smirnov, the tail and wedge shares).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .vmath import vexp, vlog

GAMMA = np.uint64(0x9E3779B97F4A7C15)
M1 = np.uint64(0xBF58476D1CE4E5B9)
M2 = np.uint64(0x94D049BB133111EB)
#: mixed into the key of the second stream (the words of rejected tries)
KEY2 = np.uint64(0xD1B54A32D192ED03)
#: counters of the second stream per normal
WORDS_PER_NORMAL = 1 << 20

#: the ziggurat of 256 layers: the base strip's right edge and the area of every layer
ZIG_R = 3.6541528853610088
ZIG_V = 4.92867323399e-3
_M52 = float(1 << 52)


def _tables():
    """``(ki, wi, fi)`` of Marsaglia and Tsang's ``zigset`` for 256 layers, 52-bit abscissae.

    Layer ``i`` spans ``[0, x_i]``; ``wi[i] = x_i / 2^52`` scales an abscissa word, ``fi[i] =
    exp(-x_i^2 / 2)``, and ``ki[i] = 2^52 x_{i-1} / x_i`` is the word below which a point of
    layer ``i`` lies under the curve for certain (``ki[0]``: the base strip's rectangle share).
    """
    ki = np.zeros(256, dtype=np.uint64)
    wi = np.zeros(256)
    fi = np.zeros(256)
    dn = tn = ZIG_R
    q = ZIG_V / math.exp(-0.5 * dn * dn)
    ki[0] = np.uint64(int((dn / q) * _M52))
    ki[1] = np.uint64(0)
    wi[0] = q / _M52
    wi[255] = dn / _M52
    fi[0] = 1.0
    fi[255] = math.exp(-0.5 * dn * dn)
    for i in range(254, 0, -1):
        dn = math.sqrt(-2.0 * math.log(ZIG_V / dn + math.exp(-0.5 * dn * dn)))
        ki[i + 1] = np.uint64(int((dn / tn) * _M52))
        tn = dn
        fi[i] = math.exp(-0.5 * dn * dn)
        wi[i] = dn / _M52
    return ki, wi, fi


KI, WI, FI = _tables()


@kernel
def splitmix(key, c):
    """Hash ``key + c * GAMMA`` with SplitMix64's output function (uint64, wrapping)."""
    z = key + c * GAMMA
    z = (z ^ (z >> np.uint64(30))) * M1
    z = (z ^ (z >> np.uint64(27))) * M2
    return z ^ (z >> np.uint64(31))


@kernel
def _uniform(key2, base, j):
    """Uniform double in ``[0, 1)`` from word ``j`` of a normal's second stream."""
    w = splitmix(key2, base + np.uint64(j))
    return float(w >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@kernel
def _normal(key, key2, i, ki, wi, fi):
    """Draw normal ``i`` of the stream (the module docstring's algorithm)."""
    r = splitmix(key, np.uint64(i))
    base = np.uint64(i) * np.uint64(WORDS_PER_NORMAL)
    j = 0
    while True:
        idx = int(r & np.uint64(0xFF))
        r = r >> np.uint64(8)
        sign = (r & np.uint64(1)) != np.uint64(0)
        rabs = np.int64((r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF))
        x = float(rabs) * wi[idx]
        if sign:
            x = -x
        if rabs < np.int64(ki[idx]):
            return x                                  # the fast path, 98.8 % of normals
        if idx == 0:                                  # the tail beyond r
            while True:
                u1 = _uniform(key2, base, j)
                u2 = _uniform(key2, base, j + 1)
                j += 2
                xx = -vlog(1.0 - u1) / ZIG_R
                yy = -vlog(1.0 - u2)
                if yy + yy > xx * xx:
                    return -(ZIG_R + xx) if sign else ZIG_R + xx
        u = _uniform(key2, base, j)
        j += 1
        if (fi[idx - 1] - fi[idx]) * u + fi[idx] < vexp(-0.5 * x * x):
            return x                                  # under the curve in the wedge
        r = splitmix(key2, base + np.uint64(j))       # a new try: a fresh word
        j += 1


@kernel
def _fill(key, key2, start, out, ki, wi, fi):
    """``out[n] = normal(start + n)``, ``out`` flat.

    The fast path is written out here without branches (the sign as ``x - 2 x s``, exact;
    the abscissa converted from int64, which the CPU does in one instruction, unlike uint64):
    a random sign branch mispredicts half the time. The 1.2 % of words it rejects take
    ``_normal``, which repeats the same first try and goes on.
    """
    mask = np.uint64(0x000FFFFFFFFFFFFF)
    for n in range(out.shape[0]):
        r = splitmix(key, np.uint64(start + n))
        idx = int(r & np.uint64(0xFF))
        r = r >> np.uint64(8)
        rabs = np.int64((r >> np.uint64(1)) & mask)
        x = float(rabs) * wi[idx]
        out[n] = x - 2.0 * x * float(np.int64(r & np.uint64(1)))
        if rabs >= np.int64(ki[idx]):
            out[n] = _normal(key, key2, start + n, ki, wi, fi)


def second_key(key: int) -> np.uint64:
    """``key2 = splitmix(key ^ KEY2, 0)``: the key of a stream's rejection words."""
    return np.uint64(_splitmix_py(int(key) ^ int(KEY2), 0))


def _splitmix_py(key: int, c: int) -> int:
    """Compute ``splitmix`` in Python integers (the reference and ``second_key``)."""
    mask = (1 << 64) - 1
    z = (key + c * int(GAMMA)) & mask
    z = ((z ^ (z >> 30)) * int(M1)) & mask
    z = ((z ^ (z >> 27)) * int(M2)) & mask
    return z ^ (z >> 31)


class CounterNormals:
    """A stream of standard normals, ``standard_normal(out=z)`` as numpy's ``Generator``.

    Parameters
    ----------
    key : int
        The stream's 64-bit key (``core.streams.replan_rng`` takes it from a ``SeedSequence``).
    start : int
        Index of the next normal (0: the stream's beginning).

    Successive calls continue the stream: ``standard_normal(out=a)`` then ``(out=b)`` fill
    ``a`` and ``b`` with normals ``0..a.size-1`` and ``a.size..a.size+b.size-1``, the same
    numbers as one call of ``a.size + b.size``.
    """

    def __init__(self, key: int, start: int = 0):
        if not (0 <= int(key) < 1 << 64) or int(start) < 0:
            raise ValueError(f"key must be in [0, 2^64) and start >= 0, got {key}, {start}")
        self.key = np.uint64(int(key))
        self.key2 = second_key(int(key))
        self.position = int(start)

    def standard_normal(self, size=None, *, out: np.ndarray | None = None) -> np.ndarray:
        """Draw the next normals into ``out`` (C-contiguous float64) or a new array of ``size``."""
        if out is None:
            out = np.empty(() if size is None else size)
        if out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError("CounterNormals: out must be a C-contiguous float64 array")
        if self.position + out.size >= 1 << 44:
            raise ValueError("CounterNormals: a stream holds at most 2^44 normals")
        _fill(self.key, self.key2, np.int64(self.position), out.reshape(-1), KI, WI, FI)
        self.position += out.size
        return out


def reference_normals(key: int, start: int, count: int) -> list[float]:
    """Draw normals ``start..start+count-1`` of stream ``key`` in plain Python (slow, obvious).

    The same algorithm as the kernel, written out with Python integers and floats (``vmath``'s
    ``exp`` and ``log``, its own tested building blocks, called one number at a time), for the
    test's bit comparison.
    """
    key = int(key)
    key2 = int(second_key(key))
    mask52 = (1 << 52) - 1
    out = []

    def uniform(base, j):
        return (_splitmix_py(key2, base + j) >> 11) * (1.0 / 9007199254740992.0)

    for i in range(start, start + count):
        r = _splitmix_py(key, i)
        base = i * WORDS_PER_NORMAL
        j = 0
        while True:
            idx = r & 0xFF
            r >>= 8
            sign = bool(r & 1)
            rabs = (r >> 1) & mask52
            x = float(rabs) * float(WI[idx])
            if sign:
                x = -x
            if rabs < int(KI[idx]):
                out.append(x)
                break
            if idx == 0:
                while True:
                    u1, u2 = uniform(base, j), uniform(base, j + 1)
                    j += 2
                    xx = -vlog(1.0 - u1) / ZIG_R
                    yy = -vlog(1.0 - u2)
                    if yy + yy > xx * xx:
                        out.append(-(ZIG_R + xx) if sign else ZIG_R + xx)
                        break
                break
            u = uniform(base, j)
            j += 1
            if (float(FI[idx - 1]) - float(FI[idx])) * u + float(FI[idx]) \
                    < vexp(-0.5 * x * x):
                out.append(x)
                break
            r = _splitmix_py(key2, base + j)
            j += 1
    return out

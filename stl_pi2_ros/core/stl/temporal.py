"""Temporal formulas ``G``, ``F`` and ``F G`` over a conjunction, and their sample windows.

See ``core.stl``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ...errors import ConfigError
from .predicates import Conjunction, _time

#: temporal operators, as integer codes used by the compiled kernels
OP_G, OP_F, OP_FG = 0, 1, 2
_OP_CODE = {"G": OP_G, "F": OP_F, "FG": OP_FG}


_TEMPORAL_RE = re.compile(
    r"^\s*(?P<op1>[FG])\s*\[\s*(?P<a>[^,\]]+)\s*,\s*(?P<b>[^\]]+)\]"
    r"(?:\s*(?P<op2>G)\s*\[\s*(?P<c>[^,\]]+)\s*,\s*(?P<d>[^\]]+)\])?\s*$")


def _parse_time(s: str, what: str) -> float:
    s = s.strip().lower()
    if s in ("inf", "infinity", "+inf", "oo"):
        return math.inf
    try:
        v = float(s)
    except ValueError:
        raise ConfigError(f"temporal bound {what}={s!r} is not a number or 'inf'") from None
    return v


@dataclass(frozen=True)
class Temporal:
    """A temporal formula: ``G[a,b] psi``, ``F[a,b] psi`` or ``F[a,b] G[c,d] psi``.

    Parameters
    ----------
    op : {'G', 'F', 'FG'}
    a, b : float
        Outer bounds in seconds; ``b`` may be ``inf``.
    psi : Conjunction
    c, d : float
        Inner ``G`` bounds of ``FG`` in seconds; ``d`` may be ``inf``.
    """

    op: str
    a: float
    b: float
    psi: Conjunction
    c: float = 0.0
    d: float = 0.0

    def __post_init__(self):
        if self.op not in ("G", "F", "FG"):
            raise ConfigError(f"temporal operator {self.op!r} is not one of 'G', 'F', 'FG'")
        for name, lo, hi in (("[a,b]", self.a, self.b), ("[c,d]", self.c, self.d)):
            if not (math.isfinite(lo) and lo >= 0 and hi >= lo):
                raise ConfigError(f"time bounds {name} = [{lo}, {hi}] must satisfy 0 <= lo <= hi")

    @classmethod
    def parse(cls, spec: str, psi: Conjunction) -> "Temporal":
        """Build from a string such as ``'F[0,7] G[0,inf]'`` or ``'G[0, 10]'``."""
        m = _TEMPORAL_RE.match(spec)
        if not m:
            raise ConfigError(
                f"temporal operator {spec!r} is not of the form 'G[a,b]', 'F[a,b]' or "
                f"'F[a,b] G[c,d]'")
        a, b = _parse_time(m["a"], "a"), _parse_time(m["b"], "b")
        if m["op2"]:
            if m["op1"] != "F":
                raise ConfigError(f"nested operator {spec!r}: only F[a,b] G[c,d] is supported")
            return cls("FG", a, b, psi, _parse_time(m["c"], "c"), _parse_time(m["d"], "d"))
        return cls(m["op1"], a, b, psi)

    @property
    def prefix(self) -> str:
        s = f"{self.op[0]}[{_time(self.a)},{_time(self.b)}]"
        if self.op == "FG":
            s += f" G[{_time(self.c)},{_time(self.d)}]"
        return s

    @property
    def text(self) -> str:
        return f"{self.prefix} {self.psi.text}"

    @property
    def is_eventually(self) -> bool:
        return self.op in ("F", "FG")

    def window(self, dt: float, T: int) -> tuple[int, int, int, int]:
        """Sample-index bounds ``(lo, hi, clo, chi)`` of the outer and inner windows.

        ``chi`` is an offset; ``-1`` stands for ``inf`` (to the end of the trace).
        """
        lo, hi = _index_range(self.a, self.b, dt, T, self.text)
        if self.op != "FG":
            return lo, hi, 0, 0
        clo = _index_lo(self.c, dt)
        chi = -1 if math.isinf(self.d) else _index_hi(self.d, dt)
        if lo + clo > T:
            raise ConfigError(f"{self.text}: the inner window starts after the horizon")
        if 0 <= chi < clo:
            raise ConfigError(f"{self.text}: inner window [{self.c}, {self.d}] s holds no "
                              f"sample at dt = {dt} s")
        return lo, hi, clo, chi

    def robustness_from_psi(self, r: np.ndarray, dt: float) -> np.ndarray:
        """Robustness at time 0 from the per-time robustness ``r`` of ``psi``, ``(..., T+1)``."""
        T = r.shape[-1] - 1
        lo, hi, clo, chi = self.window(dt, T)
        if self.op == "G":
            return np.min(r[..., lo:hi + 1], axis=-1)
        if self.op == "F":
            return np.max(r[..., lo:hi + 1], axis=-1)
        # inner[s] = min r[s+clo : s+chi+1] (clipped to the trace), for s = lo..hi
        if chi < 0:
            suffix = np.minimum.accumulate(r[..., ::-1], axis=-1)[..., ::-1]
            inner = suffix[..., lo + clo:]
        else:
            inner = sliding_min(r[..., lo + clo:], chi - clo + 1)
        n = hi - lo + 1
        return np.max(inner[..., :n], axis=-1)


def _index_lo(a: float, dt: float) -> int:
    return int(math.ceil(a / dt - 1e-9))


def _index_hi(b: float, dt: float) -> int:
    return int(math.floor(b / dt + 1e-9))


def _index_range(a: float, b: float, dt: float, T: int, what: str) -> tuple[int, int]:
    lo = _index_lo(a, dt)
    hi = T if math.isinf(b) else min(_index_hi(b, dt), T)
    if lo > T:
        raise ConfigError(f"{what}: window [{a}, {b}] s starts after the horizon {T * dt} s")
    if hi < lo:
        raise ConfigError(f"{what}: window [{a}, {b}] s holds no sample at dt = {dt} s")
    return lo, hi


def sliding_min(r: np.ndarray, w: int) -> np.ndarray:
    """``out[..., s] = min(r[..., s:s+w])`` along the last axis, windows clipped at the end.

    Van Herk / Gil-Werman: block-wise prefix and suffix minima, O(len) for any ``w``.
    """
    if w < 1:
        raise ValueError(f"window width must be >= 1, got {w}")
    L = r.shape[-1]
    if w == 1 or L == 0:
        return r.copy()
    nb = -(-L // w)
    pad = nb * w - L + w                      # one extra block of +inf for the clipped end
    rp = np.concatenate([r, np.full(r.shape[:-1] + (pad,), np.inf)], axis=-1)
    blocks = rp.reshape(r.shape[:-1] + (nb + 1, w))
    g = np.minimum.accumulate(blocks, axis=-1).reshape(rp.shape)          # prefix within block
    hs = np.minimum.accumulate(blocks[..., ::-1], axis=-1)[..., ::-1].reshape(rp.shape)
    return np.minimum(hs[..., :L], g[..., w - 1:w - 1 + L])

"""Signal temporal logic: the PPC fragment, its exact robustness and its smooth gradient.

The fragment (paper Eq. elementarySTL) is

.. math::

    \\psi := \\mu \\mid \\psi_1 \\wedge \\psi_2, \\qquad
    \\phi := G_{[a,b]}\\psi \\mid F_{[a,b]}\\psi \\mid F_{[a,b]} G_{[c,d]}\\psi, \\qquad
    \\varphi := \\phi_1 \\wedge \\dots \\wedge \\phi_M .

Symbols
-------
===============  =====================  ==================================================
paper            code                   meaning
===============  =====================  ==================================================
``h^mu(x)``      ``Predicate.h``        predicate function, true where ``h >= 0``
``psi``          ``Conjunction``        non-temporal formula (conjunction of predicates)
``phi_i``        ``Temporal``           temporal formula, one subtask
``varphi``       ``Task``               the whole task, conjunction of the ``phi_i``
``rho^psi(t)``   ``rho_psi``            per-time robustness of ``psi``, shape (..., T+1, M)
``rho^varphi``   ``robustness``         robustness at time 0, shape (...)
``T``            ``T``                  number of steps; a trace has ``T + 1`` samples
``dt``           ``dt``                 seconds per step
===============  =====================  ==================================================

States stack the robots in order, ``x = [p_1; p_2; ...]``: robot ``i`` (1-based in files and
STL strings, 0-based in code) owns columns ``2i, 2i+1``.

Every predicate is affine in one 2-vector built from the robots' positions,
``v(x) = sum_j w_j p_j - c``:

* ``norm_le``: ``h = r - |v|`` (a robot within a disc, two robots at most ``r`` apart, a robot
  near the centroid of others);
* ``norm_ge``: ``h = |v| - r`` (outside a disc, at least ``r`` apart, away from a centroid);
* ``linear``: ``h = a . v - r`` with ``c = 0`` (a half-plane; with a unit ``a`` it is the signed
  distance to the boundary line).

Decisions (docs/decisions.md §8)
------------------------
* Evaluation uses the exact min/max robustness. The smooth conjunction
  ``-ln sum_j exp(-rho_j)`` is used only by the PPC base law (``Conjunction.smooth``), both for
  the value inside ``xi`` and its gradient, so the law acts on one differentiable function.
  For a single predicate the two coincide.
* The gradient of ``|v|`` at ``v = 0`` is taken as zero.
* Time bounds are seconds. ``[a, b]`` covers the samples ``k`` with ``a <= k dt <= b`` (with a
  1e-9 relative tolerance for rounding); ``inf`` and any bound past the horizon end at ``T``
  (finite-trace semantics: windows are clipped to the trace). A window that starts after the
  horizon is rejected when the task is bound to a horizon.
* ``F[a,b] G[c,d] psi`` is ``max_{t1 in [a,b]} min_{t2 in [t1+c, t1+d]} rho^psi(t2)``, computed in
  O(T) with suffix minima (``d = inf``) or a sliding minimum.
* NaN (a state that never came, a diverged rollout) is never satisfaction: a NaN predicate makes
  its conjunction NaN, and a NaN anywhere in the samples an operator reads makes the operator
  NaN (as numpy's ``min``, ``max`` and ``minimum.accumulate`` propagate it).

Two implementations
-------------------
``Conjunction.robustness`` and ``Temporal.robustness_from_psi`` are the readable numpy version
(the van Herk / Gil-Werman ``sliding_min`` for a bounded inner ``G``). ``Task`` evaluates with
compiled kernels: ``trace_robustness`` takes one trace from the states to ``rho^psi`` (column
by column, vectorised over time), each subtask's robustness and the task's, and
``temporal_robustness`` does the temporal part from a given ``rho^psi``; the batch kernels run
them in parallel over traces, a single trace calls them directly (no thread start). The
tables they take are built once per task: ``Task.flat`` (the predicates) and ``Task.windows``
(per subtask its operator code and sample windows). Max and min do not round, so the two
implementations agree exactly on the same ``rho^psi`` (test_stl checks).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np
from numba import prange

from .errors import ConfigError, ShapeError
from .jit import kernel

#: predicate kinds, as integer codes used by the compiled kernels
NORM_LE, NORM_GE, LINEAR = 0, 1, 2
_KIND_CODE = {"norm_le": NORM_LE, "norm_ge": NORM_GE, "linear": LINEAR}
#: temporal operators, as integer codes used by the compiled kernels
OP_G, OP_F, OP_FG = 0, 1, 2
_OP_CODE = {"G": OP_G, "F": OP_F, "FG": OP_FG}


def _num(v: float) -> str:
    """Format a number for STL strings: ``2.0``, ``4.2``, ``0.1``, ``inf``."""
    v = float(v)
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def _time(v: float) -> str:
    """Format a time bound: ``0``, ``7``, ``2.5``, ``inf``."""
    v = float(v)
    if math.isinf(v):
        return "inf"
    return f"{v:g}"


@dataclass(frozen=True)
class Predicate:
    """An affine-in-``v`` predicate ``h(x) >= 0``; see the module docstring.

    Parameters
    ----------
    kind : {'norm_le', 'norm_ge', 'linear'}
    weights : tuple of float, length R
        ``w_j`` of ``v = sum_j w_j p_j - c``.
    center : (float, float)
        ``c`` (metres).
    radius : float
        ``r`` (metres); for ``linear`` the offset.
    normal : (float, float)
        ``a``, only for ``linear``.
    text : str
        The STL string of the predicate, e.g. ``|p1 - (2.0, 4.2)| <= 0.1``.
    """

    kind: str
    weights: tuple[float, ...]
    center: tuple[float, float]
    radius: float
    text: str
    normal: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if self.kind not in _KIND_CODE:
            raise ConfigError(f"predicate kind {self.kind!r} is not one of {sorted(_KIND_CODE)}")
        if not all(math.isfinite(w) for w in self.weights):
            raise ConfigError(f"predicate {self.text!r}: weights must be finite")

    @property
    def code(self) -> int:
        return _KIND_CODE[self.kind]

    @property
    def n_robots(self) -> int:
        return len(self.weights)

    # ----- constructors, one per shape of the vocabulary -----------------------------------
    @staticmethod
    def _w(n_robots: int, coeffs: dict[int, float]) -> tuple[float, ...]:
        w = [0.0] * n_robots
        for i, c in coeffs.items():
            w[i] += c
        return tuple(w)

    @classmethod
    def near_point(cls, robot: int, center, radius: float, n_robots: int, *, within=True):
        """``|p_robot - c| <= r`` (``within``) or ``>= r``; ``robot`` is 0-based."""
        c = (float(center[0]), float(center[1]))
        op = "<=" if within else ">="
        text = f"|p{robot + 1} - ({_num(c[0])}, {_num(c[1])})| {op} {_num(radius)}"
        return cls("norm_le" if within else "norm_ge", cls._w(n_robots, {robot: 1.0}), c,
                   float(radius), text)

    @classmethod
    def pair_distance(cls, i: int, j: int, distance: float, n_robots: int, *, at_most=True):
        """``|p_i - p_j| <= d`` (``at_most``) or ``>= d``; 0-based robots."""
        if i == j:
            raise ConfigError(f"a pair distance needs two different robots, got {i + 1} twice")
        op = "<=" if at_most else ">="
        text = f"|p{i + 1} - p{j + 1}| {op} {_num(distance)}"
        return cls("norm_le" if at_most else "norm_ge", cls._w(n_robots, {i: 1.0, j: -1.0}),
                   (0.0, 0.0), float(distance), text)

    @classmethod
    def near_centroid(cls, robot: int, others, radius: float, n_robots: int, *, within=True):
        """``|p_robot - mean(p_others)| <= r`` (``within``) or ``>= r``; 0-based robots."""
        others = [int(o) for o in others]
        if not others or robot in others or len(set(others)) != len(others):
            raise ConfigError(
                f"centroid predicate: 'others' must be distinct robots other than {robot + 1}, "
                f"got {[o + 1 for o in others]}")
        coeffs = {robot: 1.0}
        for o in others:
            coeffs[o] = -1.0 / len(others)
        op = "<=" if within else ">="
        names = " + ".join(f"p{o + 1}" for o in others)
        cen = f"({names})/{len(others)}" if len(others) > 1 else names
        text = f"|p{robot + 1} - {cen}| {op} {_num(radius)}"
        return cls("norm_le" if within else "norm_ge", cls._w(n_robots, coeffs), (0.0, 0.0),
                   float(radius), text)

    @classmethod
    def halfplane(cls, robot: int, normal, offset: float, n_robots: int):
        """``a . p_robot >= offset``; 0-based robot."""
        a = (float(normal[0]), float(normal[1]))
        if a == (0.0, 0.0):
            raise ConfigError("half-plane normal must not be (0, 0)")
        text = f"{_num(a[0])}*p{robot + 1}.x + {_num(a[1])}*p{robot + 1}.y >= {_num(offset)}"
        return cls("linear", cls._w(n_robots, {robot: 1.0}), (0.0, 0.0), float(offset), text,
                   normal=a)

    # ----- evaluation ----------------------------------------------------------------------
    def _v(self, x: np.ndarray) -> np.ndarray:
        p = x.reshape(x.shape[:-1] + (self.n_robots, 2))
        return np.einsum("...jk,j->...k", p, np.asarray(self.weights)) - np.asarray(self.center)

    def h(self, x: np.ndarray) -> np.ndarray:
        """Predicate value for states ``x`` of shape ``(..., n)``; returns ``(...)``."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != 2 * self.n_robots:
            raise ShapeError(f"expected states with {2 * self.n_robots} columns, got {x.shape}")
        v = self._v(x)
        if self.kind == "linear":
            return v @ np.asarray(self.normal) - self.radius
        d = np.sqrt(np.sum(v * v, axis=-1))
        return self.radius - d if self.kind == "norm_le" else d - self.radius

    def grad(self, x: np.ndarray) -> np.ndarray:
        """Analytic gradient ``dh/dx`` of shape ``(..., n)``."""
        x = np.asarray(x, dtype=float)
        v = self._v(x)
        if self.kind == "linear":
            dv = np.broadcast_to(np.asarray(self.normal), v.shape)
        else:
            d = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
            unit = np.divide(v, d, out=np.zeros_like(v), where=d > 0)
            dv = -unit if self.kind == "norm_le" else unit
        g = np.asarray(self.weights)[:, None] * dv[..., None, :]
        return g.reshape(x.shape)


@dataclass(frozen=True)
class Conjunction:
    """A non-temporal formula ``psi = mu_1 and ... and mu_P``."""

    predicates: tuple[Predicate, ...]

    def __post_init__(self):
        if not self.predicates:
            raise ConfigError("a non-temporal formula needs at least one predicate")
        if len({p.n_robots for p in self.predicates}) != 1:
            raise ConfigError("all predicates of a formula must refer to the same robot count")

    @property
    def text(self) -> str:
        return " & ".join(f"({p.text})" for p in self.predicates)

    def robustness(self, x: np.ndarray) -> np.ndarray:
        """Exact robustness ``min_j h_j(x)``, shape ``x.shape[:-1]``."""
        return np.min(np.stack([p.h(x) for p in self.predicates]), axis=0)

    def smooth(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smooth under-approximation and its gradient.

        .. math:: \\tilde\\rho = -\\ln \\sum_j e^{-h_j(x)}, \\qquad
                  \\nabla\\tilde\\rho = \\sum_j \\mathrm{softmax}(-h)_j \\nabla h_j

        Returns ``(rho, grad)`` with shapes ``(...)`` and ``(..., n)``. A single predicate
        returns ``h`` itself.
        """
        h = np.stack([p.h(x) for p in self.predicates])          # (P, ...)
        g = np.stack([p.grad(x) for p in self.predicates])       # (P, ..., n)
        if len(self.predicates) == 1:
            return h[0], g[0]
        return smooth_min(h, g)


def smooth_min(h: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``-ln sum_j exp(-h_j)`` over axis 0 and its gradient from the parts' gradients ``g``.

    Computed stably as ``m - ln sum_j exp(-(h_j - m))`` with ``m = min_j h_j``.
    """
    m = np.min(h, axis=0)
    e = np.exp(-(h - m))
    s = np.sum(e, axis=0)
    rho = m - np.log(s)
    wts = e / s
    return rho, np.sum(wts[..., None] * g, axis=0)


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


@dataclass(frozen=True)
class Task:
    """The conjunction of temporal formulas, ``varphi = phi_1 and ... and phi_M``.

    ``dt`` binds time bounds (seconds) to sample indices. Built once: ``flat`` (the predicates
    as ``FlatPredicates``) and ``windows`` (``window_table``), the tables of the kernels.
    """

    subtasks: tuple[Temporal, ...]
    dt: float
    T: int
    n_robots: int = field(default=0)

    def __post_init__(self):
        if not self.subtasks:
            raise ConfigError("a task needs at least one temporal formula")
        for s in self.subtasks:
            s.window(self.dt, self.T)          # rejects windows outside the horizon
        flat = FlatPredicates.of(self)
        object.__setattr__(self, "flat", flat)
        object.__setattr__(self, "windows", window_table(self.subtasks, self.dt, self.T))
        object.__setattr__(self, "_n", 2 * flat.W.shape[1])
        object.__setattr__(self, "_tables", flat.arrays + (self.windows,))

    @property
    def M(self) -> int:
        return len(self.subtasks)

    @property
    def text(self) -> str:
        return " & ".join(f"({s.text})" if len(self.subtasks) > 1 else s.text
                          for s in self.subtasks)

    def _check(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim < 2 or x.shape[-2] != self.T + 1:
            raise ShapeError(f"expected states of shape (..., {self.T + 1}, n), got {x.shape}")
        if x.shape[-1] != self._n:
            raise ShapeError(f"expected {self._n} state columns, got {x.shape}")
        return x

    def evaluate(self, x, *, psi: bool = True):
        """``(rho_psi, subtask robustness, robustness)`` of states ``x (..., T+1, n)`` in one pass.

        Shapes ``(..., T+1, M)``, ``(..., M)`` and ``(...)`` (a NumPy scalar for one trace).
        ``rho_psi`` is None with ``psi=False``; the kernel then evaluates the predicates only at
        the samples the temporal operators read.
        """
        x = self._check(x)
        S, M = self.T + 1, self.M
        if x.ndim == 2:                  # one trace: the serial kernel, no threads to start
            r = np.empty((S if psi else 0, M))
            sub = np.empty(M)
            rho = trace_robustness(np.ascontiguousarray(x), *self._tables, r, sub)
            return (r if psi else None), sub, np.float64(rho)
        lead = x.shape[:-2]
        xb = np.ascontiguousarray(x.reshape((-1,) + x.shape[-2:]))
        B = xb.shape[0]
        r = np.empty((B, S if psi else 0, M))
        sub = np.empty((B, M))
        rho = np.empty(B)
        if B == 1:
            rho[0] = trace_robustness(xb[0], *self._tables, r[0], sub[0])
        else:
            _trace_batch(xb, *self._tables, r, sub, rho)
        return ((r.reshape(lead + (S, M)) if psi else None), sub.reshape(lead + (M,)),
                rho.reshape(lead))

    def _from_psi(self, rho_psi):
        """``(subtask robustness, robustness)`` from ``rho_psi (..., T+1, M)``."""
        r = np.asarray(rho_psi, dtype=float)
        if r.ndim < 2 or r.shape[-2:] != (self.T + 1, self.M):
            raise ShapeError(f"expected rho_psi of shape (..., {self.T + 1}, {self.M}), "
                             f"got {r.shape}")
        M = self.M
        if r.ndim == 2:
            sub = np.empty(M)
            rho = temporal_robustness(np.ascontiguousarray(r), self.windows, sub)
            return sub, np.float64(rho)
        lead = r.shape[:-2]
        rb = np.ascontiguousarray(r.reshape((-1,) + r.shape[-2:]))
        B = rb.shape[0]
        sub = np.empty((B, M))
        rho = np.empty(B)
        if B == 1:
            rho[0] = temporal_robustness(rb[0], self.windows, sub[0])
        else:
            _temporal_batch(rb, self.windows, sub, rho)
        return sub.reshape(lead + (M,)), rho.reshape(lead)

    def psi_robustness(self, x) -> np.ndarray:
        """Per-time exact robustness of each subtask's ``psi``: ``(..., T+1, n) -> (..., T+1, M)``.

        Compiled (``trace_robustness``); ``Conjunction.robustness`` is the readable numpy version.
        """
        return self.evaluate(x)[0]

    def subtask_robustness(self, x=None, *, rho_psi=None) -> np.ndarray:
        """Robustness of each ``phi_i`` at time 0, shape ``(..., M)``.

        From the states ``x`` or, where the caller has it, from ``rho_psi (..., T+1, M)``.
        Compiled; ``Temporal.robustness_from_psi`` is the readable numpy version.
        """
        if rho_psi is not None:
            return self._from_psi(rho_psi)[0]
        return self.evaluate(x, psi=False)[1]

    def robustness(self, x=None, *, rho_psi=None) -> np.ndarray:
        """Robustness of the task at time 0, ``min_i rho^{phi_i}``, shape ``(...)``."""
        if rho_psi is not None:
            return self._from_psi(rho_psi)[1]
        return self.evaluate(x, psi=False)[2]


def window_table(subtasks, dt: float, T: int) -> np.ndarray:
    """Each subtask's operator and sample windows, as the kernels take them: ``(M, 7)`` int64.

    Row ``i``: ``op`` (``OP_G``, ``OP_F``, ``OP_FG``), ``lo, hi, clo, chi``
    (``Temporal.window``; ``chi = -1`` for ``inf``), and ``first, last``: the samples the
    operator reads, ``[lo, hi]`` for ``G`` and ``F``, ``[lo + clo, min(hi + chi, T)]`` for
    ``FG`` (``T`` for ``chi = -1``).
    """
    rows = []
    for s in subtasks:
        lo, hi, clo, chi = s.window(dt, T)
        if s.op == "FG":
            first, last = lo + clo, (T if chi < 0 else min(hi + chi, T))
        else:
            first, last = lo, hi
        rows.append((_OP_CODE[s.op], lo, hi, clo, chi, first, last))
    return np.array(rows, dtype=np.int64).reshape(-1, 7)


@dataclass(frozen=True, eq=False)
class FlatPredicates:
    """All predicates of a task as flat arrays, ordered by subtask (for compiled kernels).

    ``kind (P,)``, ``W (P, R)``, ``C (P, 2)``, ``Rr (P,)`` (radius or offset), ``A (P, 2)``
    (half-plane normal) and ``sub_start (M+1,)``: subtask ``i`` owns rows
    ``sub_start[i]:sub_start[i+1]``.
    """

    kind: np.ndarray
    W: np.ndarray
    C: np.ndarray
    Rr: np.ndarray
    A: np.ndarray
    sub_start: np.ndarray

    @property
    def arrays(self) -> tuple:
        """``(kind, W, C, Rr, A, sub_start)``, the order the kernels take them in."""
        return (self.kind, self.W, self.C, self.Rr, self.A, self.sub_start)

    @classmethod
    def of(cls, task: "Task") -> "FlatPredicates":
        preds = [p for s in task.subtasks for p in s.psi.predicates]
        R = preds[0].n_robots
        if any(p.n_robots != R for p in preds):
            raise ConfigError("all predicates of a task must refer to the same robot count")
        starts = np.cumsum([0] + [len(s.psi.predicates) for s in task.subtasks])
        return cls(kind=np.array([p.code for p in preds], dtype=np.int64),
                   W=np.array([p.weights for p in preds], dtype=float),
                   C=np.array([p.center for p in preds], dtype=float),
                   Rr=np.array([p.radius for p in preds], dtype=float),
                   A=np.array([p.normal for p in preds], dtype=float),
                   sub_start=starts.astype(np.int64))


@kernel(inline="always", error_model="numpy")
def predicate_v_cols(X, j, W, C, vx, vy):
    """``v_j(x) = sum_r W[j, r] p_r - C[j]`` of ``L`` states held as columns, ``X (n, L)``,
    into ``vx, vy (L,)``: the PPC kernels' ``v``.

    Start at ``-c``, add ``w_r p_r`` robot by robot, the rollouts innermost so that the loops
    vectorise. ``predicate_column`` computes the same sums in the same order for a whole trace,
    so the law and the robustness see the same bits (test_stl checks).
    """
    L = X.shape[1]
    cx = -C[j, 0]
    cy = -C[j, 1]
    for b in range(L):
        vx[b] = cx
        vy[b] = cy
    for r in range(W.shape[1]):
        w = W[j, r]
        if w != 0.0:
            for b in range(L):
                vx[b] += w * X[2 * r, b]
                vy[b] += w * X[2 * r + 1, b]


@kernel
def predicate_column(xT, j, kind, W, C, Rr, A, t0, t1, vx, vy, out):
    """``out[t] = h_j(x_t)`` for ``t = t0..t1`` of one trace ``xT (n, T+1)`` (time last).

    ``predicate_v_cols`` term by term, over the whole column, which the compiler vectorises
    over time. ``vx``, ``vy`` (T+1,) are scratch.
    """
    # the loops index slices from 0: a start the compiler cannot prove non-negative costs a
    # wraparound check per element and the vector loop
    L = t1 + 1 - t0
    ax = vx[t0:t1 + 1]
    ay = vy[t0:t1 + 1]
    o = out[t0:t1 + 1]
    c0 = C[j, 0]
    c1 = C[j, 1]
    R = W.shape[1]
    r0 = 0
    while r0 < R and W[j, r0] == 0.0:
        r0 += 1
    if r0 == R:
        for t in range(L):
            ax[t] = -c0
            ay[t] = -c1
    else:
        w = W[j, r0]
        px = xT[2 * r0][t0:t1 + 1]
        py = xT[2 * r0 + 1][t0:t1 + 1]
        for t in range(L):
            ax[t] = -c0 + w * px[t]
            ay[t] = -c1 + w * py[t]
        for r in range(r0 + 1, R):
            w = W[j, r]
            if w != 0.0:
                px = xT[2 * r][t0:t1 + 1]
                py = xT[2 * r + 1][t0:t1 + 1]
                for t in range(L):
                    ax[t] += w * px[t]
                    ay[t] += w * py[t]
    k = kind[j]
    rr = Rr[j]
    if k == LINEAR:
        a0 = A[j, 0]
        a1 = A[j, 1]
        for t in range(L):
            o[t] = a0 * ax[t] + a1 * ay[t] - rr
    elif k == NORM_LE:
        for t in range(L):
            o[t] = rr - np.sqrt(ax[t] * ax[t] + ay[t] * ay[t])
    else:
        for t in range(L):
            o[t] = np.sqrt(ax[t] * ax[t] + ay[t] * ay[t]) - rr


@kernel
def psi_column(xT, i, kind, W, C, Rr, A, sub_start, t0, t1, vx, vy, h, out):
    """``out[t] = rho^psi_i(x_t) = min_j h_j(x_t)`` for ``t = t0..t1``; ``h`` (T+1,) is scratch."""
    j0 = sub_start[i]
    predicate_column(xT, j0, kind, W, C, Rr, A, t0, t1, vx, vy, out)
    o = out[t0:t1 + 1]
    hh = h[t0:t1 + 1]
    for j in range(j0 + 1, sub_start[i + 1]):
        predicate_column(xT, j, kind, W, C, Rr, A, t0, t1, vx, vy, h)
        for t in range(t1 + 1 - t0):
            a = o[t]
            b = hh[t]
            # a NaN predicate makes the conjunction NaN wherever it stands: take b when it is
            # smaller or NaN, and never replace a NaN already taken
            o[t] = b if (a == a and not b >= a) else a


@kernel
def _window_min(r):
    # four running minima: the comparisons of one do not wait for the others'
    m0 = np.inf
    m1 = np.inf
    m2 = np.inf
    m3 = np.inf
    n = r.shape[0]
    t = 0
    while t + 4 <= n:
        a = r[t]
        b = r[t + 1]
        c = r[t + 2]
        d = r[t + 3]
        m0 = a if a < m0 else m0
        m1 = b if b < m1 else m1
        m2 = c if c < m2 else m2
        m3 = d if d < m3 else m3
        t += 4
    while t < n:
        a = r[t]
        m0 = a if a < m0 else m0
        t += 1
    m0 = m1 if m1 < m0 else m0
    m2 = m3 if m3 < m2 else m2
    return m2 if m2 < m0 else m0


@kernel
def _window_max(r):
    m0 = -np.inf
    m1 = -np.inf
    m2 = -np.inf
    m3 = -np.inf
    n = r.shape[0]
    t = 0
    while t + 4 <= n:
        a = r[t]
        b = r[t + 1]
        c = r[t + 2]
        d = r[t + 3]
        m0 = a if a > m0 else m0
        m1 = b if b > m1 else m1
        m2 = c if c > m2 else m2
        m3 = d if d > m3 else m3
        t += 4
    while t < n:
        a = r[t]
        m0 = a if a > m0 else m0
        t += 1
    m0 = m1 if m1 > m0 else m0
    m2 = m3 if m3 > m2 else m2
    return m2 if m2 > m0 else m0


@kernel
def temporal_fold(r, windows, i, q):
    """``rho^{phi_i}`` at time 0 from the per-time robustness ``r (T+1,)`` of its ``psi``.

    ``windows`` is ``Task.windows``; only ``r[first..last]`` is read. ``q`` (T+1,) int64 is
    scratch for the sliding minimum (a monotone queue of sample indices).
    """
    T = r.shape[0] - 1
    op = windows[i, 0]
    lo = windows[i, 1]
    hi = windows[i, 2]
    clo = windows[i, 3]
    chi = windows[i, 4]
    first = windows[i, 5]
    u = r[first:windows[i, 6] + 1]       # the samples read, indexed from 0 (t = first + k)
    nan = False
    for k in range(u.shape[0]):
        nan |= u[k] != u[k]
    if nan:
        return np.nan
    if op == OP_G:
        return _window_min(u)
    if op == OP_F:
        return _window_max(u)
    # F[lo,hi] G[clo,chi]: the max over t1 = lo..last1 of the min over the inner window
    # [t1 + clo, min(t1 + chi, T)]; instants t1 whose inner window starts after T are dropped.
    # Here first = lo + clo, so t1 = lo + k has its window from u[k].
    n1 = min(hi, T - clo) - lo + 1
    best = -np.inf
    if chi < 0:
        # suffix minimum, from the end
        m = np.inf
        for k in range(u.shape[0] - 1, -1, -1):
            v = u[k]
            m = v if v < m else m
            if k < n1 and m > best:
                best = m
        return best
    w = chi - clo + 1                    # inner window width
    L = u.shape[0]
    head = 0
    tail = 0
    nxt = 0                              # the next sample to enter the queue
    for k in range(n1):
        end = min(k + w, L)
        while nxt < end:
            v = u[nxt]
            while tail > head and u[q[tail - 1]] >= v:
                tail -= 1
            q[tail] = nxt
            tail += 1
            nxt += 1
        while q[head] < k:
            head += 1
        m = u[q[head]]
        if m > best:
            best = m
    return best


@kernel
def trace_robustness(x, kind, W, C, Rr, A, sub_start, windows, rho_psi, sub):
    """One trace ``x (T+1, n)``: ``sub[i] = rho^{phi_i}``; returns ``min_i sub[i]``.

    With ``rho_psi`` of shape ``(T+1, M)`` it also gets every sample's ``rho^psi``; with
    ``rho_psi`` of shape ``(0, M)`` the predicates are evaluated only at the samples each
    operator reads.
    """
    S, n = x.shape
    M = windows.shape[0]
    full = rho_psi.shape[0] == S
    t_lo = 0
    t_hi = S - 1
    if not full:
        t_lo = S
        t_hi = 0
        for i in range(M):
            t_lo = min(t_lo, windows[i, 5])
            t_hi = max(t_hi, windows[i, 6])
    buf = np.empty((n + 3 + M, S))
    xT = buf[:n]
    xs = x[t_lo:t_hi + 1]
    for r in range(n // 2):              # transposed, one robot's (p_x, p_y) at a time
        px = xT[2 * r][t_lo:t_hi + 1]
        py = xT[2 * r + 1][t_lo:t_hi + 1]
        for t in range(xs.shape[0]):
            px[t] = xs[t, 2 * r]
            py[t] = xs[t, 2 * r + 1]
    vx = buf[n]
    vy = buf[n + 1]
    h = buf[n + 2]
    cols = buf[n + 3:]                   # rho^psi, (M, T+1)
    q = np.empty(S, dtype=np.int64)
    rho = np.inf
    for i in range(M):
        t0 = 0 if full else windows[i, 5]
        t1 = S - 1 if full else windows[i, 6]
        psi_column(xT, i, kind, W, C, Rr, A, sub_start, t0, t1, vx, vy, h, cols[i])
        v = temporal_fold(cols[i], windows, i, q)
        sub[i] = v
        if rho == rho and not v >= rho:          # NaN-propagating min, as np.min
            rho = v
    if full:
        for t in range(S):
            for i in range(M):
                rho_psi[t, i] = cols[i, t]
    return rho


@kernel
def temporal_robustness(rho_psi, windows, sub):
    """One trace's ``rho_psi (T+1, M)``: ``sub[i] = rho^{phi_i}``; returns ``min_i sub[i]``."""
    S, M = rho_psi.shape
    col = np.empty(S)
    q = np.empty(S, dtype=np.int64)
    rho = np.inf
    for i in range(M):
        # a contiguous copy: the fold reads it faster, and it is compiled for one layout only
        for t in range(S):
            col[t] = rho_psi[t, i]
        v = temporal_fold(col, windows, i, q)
        sub[i] = v
        if rho == rho and not v >= rho:
            rho = v
    return rho


@kernel(parallel=True)
def _trace_batch(x, kind, W, C, Rr, A, sub_start, windows, rho_psi, sub, rho):
    """``trace_robustness`` of every trace of ``x (B, T+1, n)``, in parallel."""
    for b in prange(x.shape[0]):
        rho[b] = trace_robustness(x[b], kind, W, C, Rr, A, sub_start, windows, rho_psi[b],
                                  sub[b])


@kernel(parallel=True)
def _temporal_batch(rho_psi, windows, sub, rho):
    """``temporal_robustness`` of every trace of ``rho_psi (B, T+1, M)``, in parallel."""
    for b in prange(rho_psi.shape[0]):
        rho[b] = temporal_robustness(rho_psi[b], windows, sub[b])

"""The task, a conjunction of temporal formulas, and the flat tables its kernels take.

See ``core.stl``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...errors import ConfigError, ShapeError
from .kernels import _temporal_batch, _trace_batch, temporal_robustness, trace_robustness
from .temporal import _OP_CODE, Temporal


@dataclass(frozen=True)
class Task:
    """The conjunction of temporal formulas, ``varphi = phi_1 and … and phi_M``.

    ``dt`` binds time bounds (seconds) to sample indices. Built once: ``flat`` (the predicates
    as ``FlatPredicates``) and ``windows`` (``window_table``), the tables of the kernels, and
    ``always`` (``always_samples``).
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
        object.__setattr__(self, "always", always_samples(self.windows, self.T))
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


def always_samples(windows: np.ndarray, T: int) -> np.ndarray:
    """Return the samples each subtask's robustness is at most: ``(M, 2)`` int64.

    Row ``i`` is ``[first, last]`` (inclusive; ``last < first`` when there is none): the
    samples ``t`` at which ``rho_i <= rho^psi_i(t)`` whatever the others hold, because every
    branch of the formula takes the minimum over ``t``. For ``G[a,b]`` every sample of the
    window; for ``F[a,b]`` none (a maximum: any one sample may carry it); for
    ``F[a,b] G[c,d]`` the samples in every inner window, ``[hi + clo, lo + chi]`` (to the end
    of the trace for ``d = inf``; inner windows that start after the trace are not read).

    Their use (``deploy.replan``): a dip at such a sample caps ``rho_i`` for every
    continuation of the trace, so once it lies in the past it says nothing about the future.
    Defining property (tested): ``rho_i(r) = min(rho_i(r'), r(t))`` for every such ``t``,
    where ``r'`` is ``r`` with ``r(t)`` raised to anything larger.
    """
    rows = []
    for op, lo, hi, clo, chi, _, _ in np.asarray(windows, dtype=np.int64):
        if op == _OP_CODE["G"]:
            rows.append((lo, hi))
        elif op == _OP_CODE["F"]:
            rows.append((0, -1))
        else:
            top = min(hi, T - clo)                # the last outer sample the kernel reads
            rows.append((top + clo, T if chi < 0 else min(lo + chi, T)))
    return np.array(rows, dtype=np.int64).reshape(-1, 2)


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

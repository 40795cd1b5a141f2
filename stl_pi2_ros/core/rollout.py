r"""Batched closed-loop rollouts: the compiled hot path.

A rollout of ``T`` steps from ``x_0`` produces states ``x`` of shape ``(B, T+1, n)`` (``T``
steps give ``T + 1`` samples) and inputs ``u`` of shape ``(B, T, m)``:

.. math:: u_t = \mathrm{sat}(\hat u(x_t, t) + k_t), \qquad
          x_{t+1} = x_t + \Delta t\,(f(x_t) + u_t + w_t)

Three entry points share one set of ``numba`` kernels, which hold states as columns
``(n, L)`` (so the loops over rollouts are innermost and vectorise) and never mix columns, so
that every execution path applies the same functions in the same order to each state and gives
the same bits however the rollouts are grouped (docs/decisions.md §14):

* ``Model.rollout``: all ``B`` rollouts and ``T`` steps fused in one parallel kernel (the
  one-process runner);
* ``Model.commands``: the saturated commands of a range of robots for a batch of states at one
  step (a controller node);
* ``Model.integrate``: one Euler step of a batch (the simulator node).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import numba
from numba import prange

from .control_laws import LAW_LIN, LAW_PPC, lin_cols, ppc_cols, saturate_add_cols
from .dynamics import euler_cols
from ..errors import ShapeError
from ..kernels.jit import kernel
from .stl import FlatPredicates


@kernel(error_model="numpy")
def _command_cols(X, t, Kff, law, K, kind, W, C, Rr, A, sub_start, gamma, rho_max, tparams,
                  mix, umax, r_lo, r_hi, work, vec, U_hat, out):
    """Saturated command of robots ``[r_lo, r_hi)`` for the states ``X (n, L)`` at step ``t``.

    ``work (4, P, L)`` and ``vec (4, L)`` are the PPC law's scratch; ``Kff`` is the feedforward
    ``k_t`` as columns; writes rows ``2r, 2r+1`` of ``out (n, L)``.
    """
    if law == LAW_PPC:
        ppc_cols(X, t, kind, W, C, Rr, A, sub_start, gamma, rho_max, tparams, mix,
                 r_lo, r_hi, work[0], work[1], work[2], work[3], vec[0], vec[1], vec[2],
                 vec[3], U_hat)
    elif law == LAW_LIN:
        lin_cols(X, K, r_lo, r_hi, U_hat)
    else:
        for e in range(2 * r_lo, 2 * r_hi):
            for b in range(X.shape[1]):
                U_hat[e, b] = 0.0
    saturate_add_cols(U_hat, Kff, umax, r_lo, r_hi, out)


def _chunks(B: int) -> int:
    """How many blocks of rollouts a batch is cut into: one per thread, of <= 128 rollouts.

    Any cut gives the same bits (columns never mix); this one keeps every thread busy and a
    block's scratch in the first-level cache.
    """
    return max(1, min(B, numba.get_num_threads()), (B + 127) // 128)


@kernel(parallel=True, error_model="numpy")
def _rollout_kernel(x0, kff, cumulative, noise, delay, hist, nc, dt, F, has_drift, law, K, kind,
                    W, C, Rr, A, sub_start, gamma, rho_max, tparams, mix, umax, xs, us):
    # x0 (1, n) for one start or (B, n) for one per rollout; the command of step t is computed
    # from the state of step max(t - delay, 0), read back from xs (already written), or for
    # t < delay from hist (H, n), the states of steps -H..-1 before the start, where it has them
    # (a rollout that continues a trace: Model.from_step)
    B, T, n = kff.shape
    P = kind.shape[0]
    nR = W.shape[1]
    has_noise = noise.shape[0] == B
    per_run = x0.shape[0] == B and B > 1
    for ci in prange(nc):
        b0 = ci * B // nc
        L = (ci + 1) * B // nc - b0
        X = np.empty((n, L))
        Xn = np.empty((n, L))
        Kc = np.zeros((n, L))
        Wc = np.zeros((n, L))
        U_hat = np.empty((n, L))
        Uc = np.empty((n, L))
        Xd = np.empty((n, L)) if delay > 0 else X
        work = np.empty((4, P, L))
        vec = np.empty((4, L))
        for b in range(L):
            r0 = b0 + b if per_run else 0
            for e in range(n):
                X[e, b] = x0[r0, e]
                xs[b0 + b, 0, e] = x0[r0, e]
        for t in range(T):
            for b in range(L):
                for e in range(n):
                    # ``cumulative``: kff holds theta and k_t = k_(t-1) + theta_t is summed
                    # here as np.cumsum does (k_0 = theta_0 itself, so a -0.0 stays -0.0)
                    if cumulative and t > 0:
                        Kc[e, b] = Kc[e, b] + kff[b0 + b, t, e]
                    else:
                        Kc[e, b] = kff[b0 + b, t, e]
                    if has_noise:
                        Wc[e, b] = noise[b0 + b, t, e]
            if delay > 0:
                H = hist.shape[0]
                if t >= delay or H < delay - t:
                    s = t - delay if t >= delay else 0
                    for b in range(L):
                        for e in range(n):
                            Xd[e, b] = xs[b0 + b, s, e]
                else:
                    for b in range(L):
                        for e in range(n):
                            Xd[e, b] = hist[H - delay + t, e]
                _command_cols(Xd, t, Kc, law, K, kind, W, C, Rr, A, sub_start, gamma, rho_max,
                              tparams, mix, umax, 0, nR, work, vec, U_hat, Uc)
            else:
                _command_cols(X, t, Kc, law, K, kind, W, C, Rr, A, sub_start, gamma, rho_max,
                              tparams, mix, umax, 0, nR, work, vec, U_hat, Uc)
            euler_cols(X, Uc, Wc, dt, F, has_drift, has_noise, Xn)
            for b in range(L):
                for e in range(n):
                    us[b0 + b, t, e] = Uc[e, b]
                    xs[b0 + b, t + 1, e] = Xn[e, b]
            X, Xn = Xn, X


@kernel(error_model="numpy")
def _commands_kernel(x, t, kff, law, K, kind, W, C, Rr, A, sub_start, gamma, rho_max,
                     tparams, mix, umax, r_lo, r_hi, out):
    B, n = x.shape
    P = kind.shape[0]
    X = np.ascontiguousarray(x.T)
    Kc = np.ascontiguousarray(kff.T)
    U_hat = np.empty((n, B))
    Uc = np.empty((n, B))
    _command_cols(X, t, Kc, law, K, kind, W, C, Rr, A, sub_start, gamma, rho_max, tparams,
                  mix, umax, r_lo, r_hi, np.empty((4, P, B)), np.empty((4, B)), U_hat, Uc)
    for b in range(B):
        for e in range(2 * r_lo, 2 * r_hi):
            out[b, e - 2 * r_lo] = Uc[e, b]


@kernel(error_model="numpy")
def _integrate_kernel(x, u, noise, dt, F, has_drift, out):
    B, n = x.shape
    has_noise = noise.shape[0] == B
    Wc = np.ascontiguousarray(noise.T) if has_noise else np.empty((n, B))
    Xn = np.empty((n, B))
    euler_cols(np.ascontiguousarray(x.T), np.ascontiguousarray(u.T), Wc, dt, F, has_drift,
               has_noise, Xn)
    for b in range(B):
        for e in range(n):
            out[b, e] = Xn[e, b]


@dataclass(frozen=True, eq=False)
class Model:
    """A scenario compiled to the flat arrays the kernels use (built by ``Scenario``).

    Attributes mirror ``_rollout_kernel``'s arguments (``pred`` holds the task's predicates);
    ``T`` is the step count, ``n`` the state and input dimension, ``R`` the robot count.
    """

    x0: np.ndarray
    dt: float
    T: int
    F: np.ndarray
    has_drift: bool
    umax: np.ndarray
    pred: FlatPredicates
    gamma: np.ndarray
    rho_max: np.ndarray
    tparams: np.ndarray
    mix: np.ndarray
    #: the kernels' argument tuple per ``(law, gain)``, built once (a controller node asks for
    #: it at every step)
    _law_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def n(self) -> int:
        return self.x0.shape[0]

    @property
    def R(self) -> int:
        return self.pred.W.shape[1]

    def _law_args(self, law: int, gain: float):
        key = (int(law), float(gain))
        args = self._law_cache.get(key)
        if args is None:
            K = gain * np.eye(self.n)
            args = (law, K, *self.pred.arrays, self.gamma, self.rho_max, self.tparams,
                    self.mix, self.umax)
            self._law_cache[key] = args
        return args

    def from_step(self, s: int, x_s: np.ndarray) -> "Model":
        """The model of the remaining horizon: start ``x_s`` at step ``s``, ``T - s`` steps.

        Step ``j`` of the returned model is step ``s + j`` of this one (its funnel edges
        ``gamma[s + j]``), so a rollout of it from ``x_s`` with the feedforward rows
        ``k_s..k_{T-1}`` continues a rollout of this model to the bit: the kernels apply the
        same functions in the same order to each state, whatever step they start from (the
        replanner, ``deploy.replan``, scores its samples with it).

        Parameters
        ----------
        s : int
            First step, ``0 <= s < T``.
        x_s : (n,) array
            State at step ``s``.
        """
        if not (isinstance(s, (int, np.integer)) and 0 <= s < self.T):
            raise ValueError(f"first step {s!r} outside 0..{self.T - 1}")
        x_s = np.array(x_s, dtype=float)
        if x_s.shape != (self.n,):
            raise ShapeError(f"state must have shape ({self.n},), got {x_s.shape}")
        return replace(self, x0=x_s, T=self.T - int(s),
                       gamma=np.ascontiguousarray(self.gamma[int(s):]))

    def rollout(self, kff: np.ndarray, noise: np.ndarray | None, law: int, gain: float = 1.0,
                *, cumulative: bool = False, out: tuple[np.ndarray, np.ndarray] | None = None,
                x0: np.ndarray | None = None, latency: int = 0,
                history: np.ndarray | None = None):
        r"""Simulate ``B`` rollouts, optionally from their own starts and with a latency.

        Under a latency of ``d`` steps the command of step ``t`` is computed from the state of
        step ``max(t - d, 0)`` (``core.conditions``):

        .. math:: u_t = \mathrm{sat}(\hat u(x_{\max(t-d, 0)}, t) + k_t)

        Parameters
        ----------
        kff : (B, T, n) array
            Feedforward ``k_t`` of each rollout; with ``cumulative``, its increments ``theta_t``
            (``k_t = sum_{t' <= t} theta_t'`` is then summed inside the kernel, with the bits of
            ``np.cumsum(theta, axis=1)``, and no ``(B, T, n)`` feedforward is ever built).
        noise : (B, T, n) array or None
            Velocity noise ``w_t`` (already scaled), or None for none.
        law : int
            ``control_laws.LAW_*`` code.
        out : ((B, T+1, n), (B, T, n)) C-contiguous float arrays, optional
            Where to write ``x`` and ``u`` (and return them). A fresh ``(B, T+1, n)`` array costs
            its first touch of every page, about a third of a three-robot batch; a training
            loop that reuses its buffers does not pay it (``runner.RolloutBuffers``).
        x0 : (B, n) array, optional
            Each rollout's start; None starts every one at the scenario's ``x0``.
        latency : int
            ``d >= 0``, in steps. ``d = 0`` and ``x0=None`` are the nominal rollout, bit for bit.
        history : (H, n) array, optional
            The states of the ``H`` steps before the start, ``x_{-H}..x_{-1}`` (the rollout
            continues a trace, ``from_step``): a command of step ``t < d`` then uses
            ``x_{t-d}`` from it where ``H >= d - t``. None (or too short): the start state.

        Returns
        -------
        x : (B, T+1, n) array
        u : (B, T, n) array
        """
        kff = np.ascontiguousarray(kff, dtype=float)
        if kff.ndim != 3 or kff.shape[1:] != (self.T, self.n):
            raise ShapeError(
                f"feedforward must have shape (B, {self.T}, {self.n}), got {kff.shape}")
        B = kff.shape[0]
        if noise is None:
            noise = np.empty((0, 0, 0))
        else:
            noise = np.ascontiguousarray(noise, dtype=float)
            if noise.shape != kff.shape:
                raise ShapeError(f"noise must have shape {kff.shape}, got {noise.shape}")
        if out is None:
            xs = np.empty((B, self.T + 1, self.n))
            us = np.empty((B, self.T, self.n))
        else:
            xs, us = out
            for a, shape in ((xs, (B, self.T + 1, self.n)), (us, (B, self.T, self.n))):
                if (not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != np.float64
                        or not a.flags.c_contiguous or not a.flags.writeable):
                    raise ShapeError(f"out arrays must be writeable C-contiguous float64 of "
                                     f"shapes {(B, self.T + 1, self.n)} and {(B, self.T, self.n)}")
        if x0 is None:
            x0 = self.x0[None]
        else:
            x0 = np.ascontiguousarray(x0, dtype=float)
            if x0.shape != (B, self.n):
                raise ShapeError(f"starts x0 must have shape ({B}, {self.n}), got {x0.shape}")
        if isinstance(latency, bool) or not isinstance(latency, (int, np.integer)) or latency < 0:
            raise ValueError(f"latency = {latency!r}: expected a whole number of steps >= 0")
        if history is None:
            history = np.empty((0, self.n))
        else:
            history = np.ascontiguousarray(history, dtype=float)
            if history.ndim != 2 or history.shape[1] != self.n:
                raise ShapeError(f"history must have shape (H, {self.n}), got {history.shape}")
        _rollout_kernel(x0, kff, bool(cumulative), noise, int(latency), history, _chunks(B),
                        self.dt,
                        self.F, self.has_drift,
                        *self._law_args(law, gain), xs, us)
        return xs, us

    def commands(self, x: np.ndarray, t: int, kff_t: np.ndarray, law: int, gain: float = 1.0,
                 robots: tuple[int, int] | None = None) -> np.ndarray:
        """Saturated commands of robots ``[r_lo, r_hi)`` at step ``t`` for states ``(B, n)``.

        ``kff_t`` is the feedforward at step ``t``, ``(B, n)``. Returns ``(B, 2 (r_hi - r_lo))``.
        """
        r_lo, r_hi = (0, self.R) if robots is None else robots
        if not (0 <= r_lo < r_hi <= self.R):
            raise ValueError(f"robot range {robots} outside 0..{self.R}")
        if not (0 <= t < self.T):
            raise ValueError(f"step {t} outside 0..{self.T - 1}")
        x = np.ascontiguousarray(x, dtype=float)
        kff_t = np.ascontiguousarray(kff_t, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n or kff_t.shape != x.shape:
            raise ShapeError(f"states and feedforward must be (B, {self.n}); got {x.shape}, "
                             f"{kff_t.shape}")
        out = np.empty((x.shape[0], 2 * (r_hi - r_lo)))
        _commands_kernel(x, t, kff_t, *self._law_args(law, gain), r_lo, r_hi, out)
        return out

    def integrate(self, x: np.ndarray, u: np.ndarray, noise: np.ndarray | None) -> np.ndarray:
        """One Euler step of a batch: ``(B, n)`` states and inputs (and noise) to ``(B, n)``."""
        x = np.ascontiguousarray(x, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n or u.shape != x.shape:
            raise ShapeError(f"states and inputs must be (B, {self.n}); got {x.shape}, {u.shape}")
        w = np.empty((0, 0)) if noise is None else np.ascontiguousarray(noise, dtype=float)
        if noise is not None and w.shape != x.shape:
            raise ShapeError(f"noise must be {x.shape}, got {w.shape}")
        out = np.empty_like(x)
        _integrate_kernel(x, u, w, self.dt, self.F, self.has_drift, out)
        return out

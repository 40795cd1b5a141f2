"""Batched closed-loop rollouts: the compiled hot path.

A rollout of ``T`` steps from ``x_0`` produces states ``x`` of shape ``(B, T+1, n)`` (``T``
steps give ``T + 1`` samples) and inputs ``u`` of shape ``(B, T, m)``:

.. math:: u_t = \\mathrm{sat}(\\hat u(x_t, t) + k_t), \\qquad
          x_{t+1} = x_t + \\Delta t\\,(f(x_t) + u_t + w_t)

Three entry points share one set of per-rollout ``numba`` kernels, so that every execution
path applies the same functions in the same order and gives the same bits (docs/decisions.md §14):

* ``Model.rollout``: all ``B`` rollouts and ``T`` steps fused in one parallel kernel (the
  one-process runner);
* ``Model.commands``: the saturated commands of a range of robots for a batch of states at one
  step (a controller node);
* ``Model.integrate``: one Euler step of a batch (the simulator node).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import prange

from .control_laws import LAW_LIN, LAW_PPC, lin_row, ppc_row, saturate_add_row
from .dynamics import euler_row
from .errors import ShapeError
from .jit import kernel
from .stl import FlatPredicates


@kernel
def _command_row(x, t, kff, law, K, kind, W, C, Rr, A, sub_start, gamma, rho_max,
                 tparams, mix, umax, r_lo, r_hi, h, s, dv, u_hat, out):
    if law == LAW_PPC:
        ppc_row(x, t, kind, W, C, Rr, A, sub_start, gamma, rho_max, tparams, mix,
                r_lo, r_hi, h, s, dv, u_hat)
    elif law == LAW_LIN:
        lin_row(x, K, r_lo, r_hi, u_hat)
    else:
        for e in range(2 * r_lo, 2 * r_hi):
            u_hat[e] = 0.0
    saturate_add_row(u_hat, kff, umax, r_lo, r_hi, out)


@kernel(parallel=True)
def _rollout_kernel(x0, kff, noise, dt, F, has_drift, law, K, kind, W, C, Rr, A, sub_start,
                    gamma, rho_max, tparams, mix, umax, xs, us):
    B, T, n = kff.shape
    P = kind.shape[0]
    nR = W.shape[1]
    has_noise = noise.shape[0] == B
    empty = np.empty(0)
    for b in prange(B):
        h = np.empty(P)
        s = np.empty(P)
        dv = np.empty((P, 2))
        u_hat = np.empty(n)
        for e in range(n):
            xs[b, 0, e] = x0[e]
        for t in range(T):
            _command_row(xs[b, t], t, kff[b, t], law, K, kind, W, C, Rr, A, sub_start, gamma,
                         rho_max, tparams, mix, umax, 0, nR, h, s, dv, u_hat, us[b, t])
            w = noise[b, t] if has_noise else empty
            euler_row(xs[b, t], us[b, t], w, dt, F, has_drift, xs[b, t + 1])


@kernel
def _commands_kernel(x, t, kff, law, K, kind, W, C, Rr, A, sub_start, gamma, rho_max,
                     tparams, mix, umax, r_lo, r_hi, out):
    B, n = x.shape
    P = kind.shape[0]
    h = np.empty(P)
    s = np.empty(P)
    dv = np.empty((P, 2))
    u_hat = np.empty(n)
    full = np.empty(n)
    for b in range(B):
        _command_row(x[b], t, kff[b], law, K, kind, W, C, Rr, A, sub_start, gamma, rho_max,
                     tparams, mix, umax, r_lo, r_hi, h, s, dv, u_hat, full)
        for e in range(2 * r_lo, 2 * r_hi):
            out[b, e - 2 * r_lo] = full[e]


@kernel
def _integrate_kernel(x, u, noise, dt, F, has_drift, out):
    B = x.shape[0]
    has_noise = noise.shape[0] == B
    empty = np.empty(0)
    for b in range(B):
        w = noise[b] if has_noise else empty
        euler_row(x[b], u[b], w, dt, F, has_drift, out[b])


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

    @property
    def n(self) -> int:
        return self.x0.shape[0]

    @property
    def R(self) -> int:
        return self.pred.W.shape[1]

    def _law_args(self, law: int, gain: float):
        K = gain * np.eye(self.n)
        return (law, K, *self.pred.arrays, self.gamma, self.rho_max, self.tparams, self.mix,
                self.umax)

    def rollout(self, kff: np.ndarray, noise: np.ndarray | None, law: int, gain: float = 1.0):
        """Simulate ``B`` rollouts.

        Parameters
        ----------
        kff : (B, T, n) array
            Feedforward ``k_t`` of each rollout.
        noise : (B, T, n) array or None
            Velocity noise ``w_t`` (already scaled), or None for none.
        law : int
            ``control_laws.LAW_*`` code.

        Returns
        -------
        x : (B, T+1, n) array
        u : (B, T, n) array
        """
        kff = np.ascontiguousarray(kff, dtype=float)
        if kff.ndim != 3 or kff.shape[1:] != (self.T, self.n):
            raise ShapeError(f"feedforward must have shape (B, {self.T}, {self.n}), got {kff.shape}")
        B = kff.shape[0]
        if noise is None:
            noise = np.empty((0, 0, 0))
        else:
            noise = np.ascontiguousarray(noise, dtype=float)
            if noise.shape != kff.shape:
                raise ShapeError(f"noise must have shape {kff.shape}, got {noise.shape}")
        xs = np.empty((B, self.T + 1, self.n))
        us = np.empty((B, self.T, self.n))
        _rollout_kernel(self.x0, kff, noise, self.dt, self.F, self.has_drift,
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

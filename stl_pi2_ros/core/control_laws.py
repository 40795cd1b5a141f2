r"""Base control laws ``u_hat(x, t)``: PPC, LIN and none; the per-robot input bound.

The policy of the paper is ``pi_theta(u_t | x_t, t) = u_hat(x_t, t) + k_t(theta)``.

Symbols
-------
=================  =============  ==========================================================
paper              code           meaning
=================  =============  ==========================================================
``u_phi_i``        (inner loop)   elementary PPC law of subtask ``i``
``eps_i``          ``eps``        ``S_i(xi_i)``, the transformed error
``beta_i``         ``mix``        weight of subtask ``i`` in the sum (default ``1/M``)
``g(x)``           (identity)     known input matrix; ``I`` for the integrator dynamics
``K_t``            ``K``          gain of the LIN law ``-K_t x`` (the paper uses ``I``)
``k_t``            ``kff``        feedforward ``cumsum(theta)``
``||u_i|| <= 1``   ``umax``       each robot's input bound (Euclidean ball)
=================  =============  ==========================================================

PPC law (docs/decisions.md §1): the sign is ``+``,

.. math:: \hat u(x, t) = \sum_i \beta_i\, S_i(\xi_i(x, t))\, g(x)^T
          \frac{\partial \tilde\rho^{\psi_i}}{\partial x}, \qquad
          \xi_i = \frac{\rho_{\max,i} - \tilde\rho^{\psi_i}}{\rho_{\max,i} - \gamma_i(t)}

because ``S >= 0`` and ``xi`` grows as ``rho`` falls, only ``+`` climbs the gradient of
``rho``. ``tilde rho`` is the smooth conjunction of the predicates of ``psi_i`` (equal to the
predicate for a single one). The law never sees the drift ``f``.

Input bound (docs/decisions.md §7): each robot's total command ``u_hat_i + k_t,i`` is projected
onto the ball ``||u_i||_2 <= umax_i``.

The kernels below work on a block of states held as columns ``(n, L)`` and a range of robots
``[r_lo, r_hi)``: the one-process rollout passes its rollouts, a controller node its robot and
the batch of one step, and every state gets the same arithmetic either way (no operation mixes
columns), so one controller process per robot reproduces the one-process rollout bit for bit.
Their ``exp``, ``log`` and ``expm1`` are ``vmath``'s, straight-line code that vectorises over
the columns with the rest (libm's calls do not; they were half of a rollout's time); the numpy
references (``funnel.Transform``, ``stl`` ``smooth``) keep numpy's and agree to a few ulp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..kernels.jit import kernel
from .stl import LINEAR, NORM_LE, predicate_v_cols
from ..kernels.vmath import vexp, vexpm1, vlog

LAW_NONE, LAW_PPC, LAW_LIN = 0, 1, 2
LAW_CODES = {"none": LAW_NONE, "ppc": LAW_PPC, "lin": LAW_LIN}


@dataclass(frozen=True)
class BaseLaw:
    """Which base law to use and its parameters.

    Parameters
    ----------
    kind : {'ppc', 'lin', 'none'}
    gain : float
        ``K_t = gain * I`` for ``lin`` (ignored otherwise).
    """

    kind: str = "ppc"
    gain: float = 1.0

    def __post_init__(self):
        if self.kind not in LAW_CODES:
            raise ConfigError(
                f"base_law.type = {self.kind!r}: expected one of {sorted(LAW_CODES)}")
        if not (math.isfinite(self.gain) and self.gain >= 0):
            raise ConfigError(f"base_law.gain = {self.gain!r} must be a finite number >= 0")

    @property
    def code(self) -> int:
        return LAW_CODES[self.kind]


@kernel(error_model="numpy", inline="always")   # inlined, its branches become vector selects
def transform_S(xi, beta, xi_c, m, alpha, kappa):
    """Scalar ``S(xi)`` held at ``S(1) = B`` for ``xi > 1`` (see ``funnel``); NaN stays NaN."""
    if xi != xi:
        return xi
    if xi <= xi_c:
        v = beta / xi_c * xi
        return v if v > 0.0 else 0.0
    xe = xi if xi < 1.0 else 1.0
    return m + alpha * vexpm1(kappa * xe)


@kernel(error_model="numpy")
def ppc_cols(X, t, kind, W, C, Rr, A, sub_start, gamma, rho_max, tparams, mix,
             r_lo, r_hi, h, s, dv0, dv1, vx, vy, rho, c, out):
    """PPC command of robots ``[r_lo, r_hi)`` for ``L`` states ``X (n, L)`` at step ``t``.

    States are columns, so every loop over them is innermost and vectorises (the rollouts
    are independent; each column gets exactly the arithmetic of one state alone). Writes
    rows ``2r, 2r+1`` of ``out (n, L)`` for those robots. Scratch: ``h, s, dv0, dv1 (P, L)``
    (predicate values, softmin weights, gradient of ``v``) and ``vx, vy, rho, c (L,)``.
    """
    M = rho_max.shape[0]
    L = X.shape[1]
    for e in range(2 * r_lo, 2 * r_hi):
        for b in range(L):
            out[e, b] = 0.0
    for i in range(M):
        j0 = sub_start[i]
        j1 = sub_start[i + 1]
        # a subtask none of the robots [r_lo, r_hi) takes part in adds nothing to their rows:
        # a controller node of one robot among M skips the others' subtasks (O(its own)
        # instead of O(M) per step); the rollout of all robots skips none
        mine = False
        for j in range(j0, j1):
            for r in range(r_lo, r_hi):
                if W[j, r] != 0.0:
                    mine = True
        if not mine:
            continue
        for j in range(j0, j1):
            predicate_v_cols(X, j, W, C, vx, vy)
            k = kind[j]
            rr = Rr[j]
            if k == LINEAR:
                a0 = A[j, 0]
                a1 = A[j, 1]
                for b in range(L):
                    h[j, b] = a0 * vx[b] + a1 * vy[b] - rr
                    dv0[j, b] = a0
                    dv1[j, b] = a1
            elif k == NORM_LE:
                for b in range(L):
                    d = np.sqrt(vx[b] * vx[b] + vy[b] * vy[b])
                    h[j, b] = rr - d
                    dv0[j, b] = -(vx[b] / d) if d > 0.0 else -0.0
                    dv1[j, b] = -(vy[b] / d) if d > 0.0 else -0.0
            else:
                for b in range(L):
                    d = np.sqrt(vx[b] * vx[b] + vy[b] * vy[b])
                    h[j, b] = d - rr
                    dv0[j, b] = vx[b] / d if d > 0.0 else 0.0
                    dv1[j, b] = vy[b] / d if d > 0.0 else 0.0
        if j1 - j0 == 1:
            for b in range(L):
                rho[b] = h[j0, b]
                s[j0, b] = 1.0
        else:
            # smooth min, shifted by the exact min (vx holds it; a NaN h is never taken)
            for b in range(L):
                vx[b] = np.inf
                vy[b] = 0.0
            for j in range(j0, j1):
                for b in range(L):
                    if h[j, b] < vx[b]:
                        vx[b] = h[j, b]
            for j in range(j0, j1):
                for b in range(L):
                    ex = vexp(-(h[j, b] - vx[b]))
                    s[j, b] = ex
                    vy[b] += ex
            for b in range(L):
                rho[b] = vx[b] - vlog(vy[b])
            for j in range(j0, j1):
                for b in range(L):
                    s[j, b] = s[j, b] / vy[b]
        top = rho_max[i]
        den = top - gamma[t, i]
        beta, xi_c, m, alpha, kappa = (tparams[i, 0], tparams[i, 1], tparams[i, 2],
                                       tparams[i, 3], tparams[i, 4])
        w_i = mix[i]
        for b in range(L):
            c[b] = w_i * transform_S((top - rho[b]) / den, beta, xi_c, m, alpha, kappa)
        for j in range(j0, j1):
            for r in range(r_lo, r_hi):
                w = W[j, r]
                if w != 0.0:
                    for b in range(L):
                        # a subtask with eps = 0 adds nothing (0 * a non-finite gradient
                        # would be NaN); + 0.0 leaves out as it is, as out is never -0.0
                        cjw = c[b] * s[j, b] * w
                        on = c[b] != 0.0
                        out[2 * r, b] += cjw * dv0[j, b] if on else 0.0
                        out[2 * r + 1, b] += cjw * dv1[j, b] if on else 0.0


@kernel(error_model="numpy")
def lin_cols(X, K, r_lo, r_hi, out):
    """LIN command ``-K x`` for robots ``[r_lo, r_hi)`` of the columns of ``X (n, L)``."""
    n, L = X.shape
    for e in range(2 * r_lo, 2 * r_hi):
        for b in range(L):
            out[e, b] = 0.0
        for j in range(n):
            kj = K[e, j]
            for b in range(L):
                out[e, b] += kj * X[j, b]
        for b in range(L):
            out[e, b] = -out[e, b]


@kernel(error_model="numpy")
def saturate_add_cols(u_hat, kff, umax, r_lo, r_hi, out):
    """``out_r = proj_{||.|| <= umax_r}(u_hat_r + kff_r)`` for robots ``[r_lo, r_hi)``.

    All arrays ``(n, L)``, one column per state.
    """
    L = u_hat.shape[1]
    for r in range(r_lo, r_hi):
        um = umax[r]
        for b in range(L):
            ux = u_hat[2 * r, b] + kff[2 * r, b]
            uy = u_hat[2 * r + 1, b] + kff[2 * r + 1, b]
            nrm = np.sqrt(ux * ux + uy * uy)
            f = um / nrm if nrm > um else 1.0
            out[2 * r, b] = ux * f if nrm > um else ux
            out[2 * r + 1, b] = uy * f if nrm > um else uy

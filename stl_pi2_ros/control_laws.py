"""Base control laws ``u_hat(x, t)``: PPC, LIN and none; the per-robot input bound.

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

.. math:: \\hat u(x, t) = \\sum_i \\beta_i\\, S_i(\\xi_i(x, t))\\, g(x)^T
          \\frac{\\partial \\tilde\\rho^{\\psi_i}}{\\partial x}, \\qquad
          \\xi_i = \\frac{\\rho_{\\max,i} - \\tilde\\rho^{\\psi_i}}{\\rho_{\\max,i} - \\gamma_i(t)}

because ``S >= 0`` and ``xi`` grows as ``rho`` falls, only ``+`` climbs the gradient of
``rho``. ``tilde rho`` is the smooth conjunction of the predicates of ``psi_i`` (equal to the
predicate for a single one). The law never sees the drift ``f``.

Input bound (docs/decisions.md §7): each robot's total command ``u_hat_i + k_t,i`` is projected onto the
ball ``||u_i||_2 <= umax_i``.

The kernels below work on one rollout and a range of robots ``[r_lo, r_hi)``, so that one
controller process per robot applies exactly the arithmetic of the one-process rollout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .jit import kernel
from .stl import LINEAR, NORM_LE, predicate_v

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
            raise ConfigError(f"base_law.type = {self.kind!r}: expected one of {sorted(LAW_CODES)}")
        if not (math.isfinite(self.gain) and self.gain >= 0):
            raise ConfigError(f"base_law.gain = {self.gain!r} must be a finite number >= 0")

    @property
    def code(self) -> int:
        return LAW_CODES[self.kind]


@kernel
def transform_S(xi, beta, xi_c, m, alpha, kappa):
    """Scalar ``S(xi)`` held at ``S(1) = B`` for ``xi > 1`` (see ``funnel``); NaN stays NaN."""
    if xi != xi:
        return xi
    if xi <= xi_c:
        v = beta / xi_c * xi
        return v if v > 0.0 else 0.0
    xe = xi if xi < 1.0 else 1.0
    return m + alpha * math.expm1(kappa * xe)


@kernel
def ppc_row(x, t, kind, W, C, Rr, A, sub_start, gamma, rho_max, tparams, mix,
            r_lo, r_hi, h, s, dv, out):
    """PPC command of robots ``[r_lo, r_hi)`` for one state ``x`` at step ``t``.

    Writes ``out[2r], out[2r+1]`` for those robots. ``h``, ``s`` (P,) and ``dv`` (P, 2) are
    scratch arrays.
    """
    M = rho_max.shape[0]
    for r in range(r_lo, r_hi):
        out[2 * r] = 0.0
        out[2 * r + 1] = 0.0
    for i in range(M):
        j0 = sub_start[i]
        j1 = sub_start[i + 1]
        hmin = np.inf
        for j in range(j0, j1):
            vx, vy = predicate_v(x, j, W, C)
            k = kind[j]
            if k == LINEAR:
                h[j] = A[j, 0] * vx + A[j, 1] * vy - Rr[j]
                dv[j, 0] = A[j, 0]
                dv[j, 1] = A[j, 1]
            else:
                d = math.sqrt(vx * vx + vy * vy)
                ux = 0.0
                uy = 0.0
                if d > 0.0:
                    ux = vx / d
                    uy = vy / d
                if k == NORM_LE:
                    h[j] = Rr[j] - d
                    dv[j, 0] = -ux
                    dv[j, 1] = -uy
                else:
                    h[j] = d - Rr[j]
                    dv[j, 0] = ux
                    dv[j, 1] = uy
            if h[j] < hmin:
                hmin = h[j]
        if j1 - j0 == 1:
            rho = h[j0]
            s[j0] = 1.0
        else:
            tot = 0.0
            for j in range(j0, j1):
                e = math.exp(-(h[j] - hmin))
                s[j] = e
                tot += e
            rho = hmin - math.log(tot)
            for j in range(j0, j1):
                s[j] = s[j] / tot
        xi = (rho_max[i] - rho) / (rho_max[i] - gamma[t, i])
        eps = transform_S(xi, tparams[i, 0], tparams[i, 1], tparams[i, 2], tparams[i, 3],
                          tparams[i, 4])
        c = mix[i] * eps
        if c == 0.0:
            continue
        for j in range(j0, j1):
            cj = c * s[j]
            for r in range(r_lo, r_hi):
                w = W[j, r]
                if w != 0.0:
                    out[2 * r] += cj * w * dv[j, 0]
                    out[2 * r + 1] += cj * w * dv[j, 1]


@kernel
def lin_row(x, K, r_lo, r_hi, out):
    """LIN command ``-K x`` for robots ``[r_lo, r_hi)``."""
    n = x.shape[0]
    for e in range(2 * r_lo, 2 * r_hi):
        acc = 0.0
        for j in range(n):
            acc += K[e, j] * x[j]
        out[e] = -acc


@kernel
def saturate_add_row(u_hat, kff, umax, r_lo, r_hi, out):
    """``out_r = proj_{||.|| <= umax_r}(u_hat_r + kff_r)`` for robots ``[r_lo, r_hi)``."""
    for r in range(r_lo, r_hi):
        ux = u_hat[2 * r] + kff[2 * r]
        uy = u_hat[2 * r + 1] + kff[2 * r + 1]
        nrm = math.sqrt(ux * ux + uy * uy)
        if nrm > umax[r]:
            f = umax[r] / nrm
            ux = ux * f
            uy = uy * f
        out[2 * r] = ux
        out[2 * r + 1] = uy

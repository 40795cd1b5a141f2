r"""Prescribed-performance funnels and the linear-exponential transform ``S``.

Symbols
-------
===============  ===============  =========================================================
paper            code             meaning
===============  ===============  =========================================================
``gamma(t)``     ``gamma``        lower funnel edge, linear from ``gamma_0`` to ``gamma_inf``
``gamma_0``      ``gamma_0``      lower edge at ``t = 0``
``gamma_inf``    ``gamma_inf``    lower edge from ``t_c`` on
``t_c``          ``t_c``          seconds over which the lower edge rises
``rho_max``      ``rho_max``      upper funnel edge (constant)
``xi``           ``xi``           normalised error ``(rho_max - rho) / (rho_max - gamma)``
``S(xi)``        ``Transform``    transform giving ``eps = S(xi)``
``beta, B``      ``beta, B``      ``S(xi_c) = beta``, ``S(1) = B``
``xi_c``         ``xi_c``         switch from the linear to the exponential part
``m, alpha``     ``m, alpha``     offset and scale of the exponential part (solved)
``kappa``        ``kappa``        rate of the exponential part (solved)
===============  ===============  =========================================================

.. math::

    S(\xi) = \begin{cases} \max(0, \tfrac{\beta}{\xi_c}\xi) & \xi \le \xi_c \\
              m + \alpha (e^{\kappa\xi} - 1) & \xi_c < \xi \le 1 \\
              B & \xi > 1 \end{cases}

The three conditions ``S(xi_c) = beta``, ``S'(xi_c) = beta / xi_c`` and ``S(1) = B`` give
``alpha = beta / (xi_c kappa e^{kappa xi_c})``, ``m = beta - alpha (e^{kappa xi_c} - 1)`` and
the scalar equation ``(e^{kappa (1 - xi_c)} - 1) / kappa = (B - beta) xi_c / beta`` for
``kappa``. Its left side rises from ``1 - xi_c`` (``kappa -> 0``) to infinity, so a root
``kappa > 0`` exists if and only if ``B > beta / xi_c``; it is found with
``scipy.optimize.brentq``.

Decision (docs/decisions.md §4 and §12): beyond the lower edge (``xi > 1``) ``S`` is held at ``B``,
so the law stays finite when exploration leaves the funnel; below zero it is 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from ..errors import ConfigError


@dataclass(frozen=True)
class Funnel:
    """The funnel ``gamma(t) < rho^psi(x(t)) < rho_max``.

    Parameters
    ----------
    rho_max : float
        Upper edge.
    gamma_0, gamma_inf : float
        Lower edge at ``t = 0`` and from ``t_c`` on; both below ``rho_max``.
    t_c : float
        Seconds over which the lower edge rises linearly (> 0).
    """

    rho_max: float
    gamma_0: float
    gamma_inf: float
    t_c: float

    def __post_init__(self):
        for k in ("rho_max", "gamma_0", "gamma_inf", "t_c"):
            if not math.isfinite(getattr(self, k)):
                raise ConfigError(f"funnel.{k} = {getattr(self, k)!r} must be a finite number")
        if self.t_c <= 0:
            raise ConfigError(f"funnel.t_c = {self.t_c!r} must be > 0 seconds")
        if not (self.rho_max > self.gamma_0 and self.rho_max > self.gamma_inf):
            raise ConfigError(
                f"funnel: rho_max = {self.rho_max} must lie above gamma_0 = {self.gamma_0} and "
                f"gamma_inf = {self.gamma_inf}")

    def gamma(self, t) -> np.ndarray:
        r"""Lower edge at times ``t`` (seconds), same shape as ``t``.

        .. math:: \gamma(t) = \gamma_0 + (\gamma_\infty - \gamma_0)\min(t / t_c, 1)
        """
        s = np.clip(np.asarray(t, dtype=float) / self.t_c, 0.0, 1.0)
        return self.gamma_0 + (self.gamma_inf - self.gamma_0) * s

    def xi(self, rho, t) -> np.ndarray:
        """Normalised error ``(rho_max - rho) / (rho_max - gamma(t))``."""
        return (self.rho_max - np.asarray(rho, dtype=float)) / (self.rho_max - self.gamma(t))


@dataclass(frozen=True)
class Transform:
    """The linear-exponential transform ``S``; see the module docstring.

    Raises
    ------
    ConfigError
        If ``beta <= 0``, ``xi_c`` not in (0, 1) or ``B <= beta / xi_c`` (no solution).
    """

    beta: float
    B: float
    xi_c: float
    m: float = field(init=False)
    alpha: float = field(init=False)
    kappa: float = field(init=False)

    def __post_init__(self):
        beta, B, xi_c = self.beta, self.B, self.xi_c
        if not (math.isfinite(beta) and beta > 0):
            raise ConfigError(f"transform.beta = {beta!r} must be a finite number > 0")
        if not (0 < xi_c < 1):
            raise ConfigError(f"transform.xi_c = {xi_c!r} must lie strictly between 0 and 1")
        if not (math.isfinite(B) and B > beta / xi_c):
            raise ConfigError(
                f"transform.B = {B!r} must exceed beta / xi_c = {beta / xi_c:.6g}: otherwise no "
                f"exponential part meets S(xi_c) = beta with slope beta/xi_c and S(1) = B")
        L = 1.0 - xi_c
        target = (B - beta) * xi_c / beta

        def f(k):
            return math.expm1(k * L) / k - target

        lo, hi = 1e-12, 1.0
        if not f(lo) < 0:
            raise ConfigError(
                f"transform: B = {B!r} is too close to beta / xi_c = {beta / xi_c:.17g} for an "
                f"exponential part to be solved (it would be a straight line)")
        while f(hi) < 0:
            hi *= 2.0
            if hi * L > 700.0:
                raise ConfigError(f"transform: B = {B!r} is too large for beta = {beta!r}, "
                                  f"xi_c = {xi_c!r} (exp(kappa (1 - xi_c)) overflows)")
        kappa = brentq(f, lo, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=500)
        alpha = beta / (xi_c * kappa * math.exp(kappa * xi_c))
        m = beta - alpha * math.expm1(kappa * xi_c)
        object.__setattr__(self, "kappa", kappa)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "m", m)

    @property
    def params(self) -> tuple[float, float, float, float, float, float]:
        """``(beta, xi_c, m, alpha, kappa, B)``, the layout used by the compiled kernels."""
        return (self.beta, self.xi_c, self.m, self.alpha, self.kappa, self.B)

    def __call__(self, xi) -> np.ndarray:
        """``S(xi)`` elementwise; see the module docstring for ``xi`` outside ``[0, 1]``."""
        xi = np.asarray(xi, dtype=float)
        lin = np.maximum(0.0, self.beta / self.xi_c * xi)
        xe = np.minimum(xi, 1.0)
        ex = self.m + self.alpha * np.expm1(self.kappa * xe)
        return np.where(xi <= self.xi_c, lin, ex)

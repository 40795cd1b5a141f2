"""PI^2 policy improvement as in Algorithm 1 of the paper, written ask/tell.

Symbols
-------
=====================  ==============  ========================================================
paper                  code            meaning
=====================  ==============  ========================================================
``theta_t^(k)``        ``theta``       mean parameters after iteration ``k``, ``(T, m)``
``hat theta_t^(k)``    ``theta_hat``   Nesterov point the next samples are drawn around
``tilde theta_t,i``    ``samples``     sampled parameters, ``(N, T, m)``
``C_t^(k)``            ``cov``         per-step sampling covariance, ``(T, m, m)``
``C_t,min``            ``cov_min``     covariance floor added at every update
``N``, ``K``           ``samples``, ``iterations``
``J_i``                ``J``           objective ``C(tau_i) + P^lam(rho_i)``, ``(N,)``
``lam``                ``lam``         penalty weight, scheduled over the iterations
``rho_min``            ``rho_min``     required robustness
``eps``                ``elite``       percentile (in %) giving ``J_eps``
``h``                  ``h``           range of the normalised costs (10)
``w_i``                ``w``           sample weights, ``(N,)``, summing to one
``alpha^(k)``          ``alpha``       Nesterov sequence, ``alpha^(0) = 1``
=====================  ==============  ========================================================

Decisions (docs/decisions.md)
------------------------
* Weights (§2): ``w_i ∝ exp(-h (J_i - J_min) / (J_eps - J_min))``, so the best sample
  gets the largest weight. If ``J_eps == J_min`` (ties, common with the time cost), the
  denominator falls back to ``J_max - J_min``; if all finite costs are equal the weights are
  uniform.
* NaN policy (§15): a sample whose objective is NaN or infinite gets weight 0 and a ``RuntimeWarning``
  names its indices; if no sample is finite, ``ValueError`` is raised.
* Sampling (§3): samples are drawn around ``theta_hat`` with the *current* covariance
  ``C_t^(k-1)`` (``sample_cov='current'``). ``'initial'`` samples with ``C_t^(0)`` as
  Algorithm 1 literally writes, which makes the adaptation dead code (and ends worse).
* Covariance centre: ``cov_center='new'`` (default) centres the update on the new mean
  ``theta^(k)``; ``'old'`` on the point the samples were drawn around (``theta_hat^(k-1)``).
* Nesterov (§13): ``theta_hat^(k) = theta^(k) + (alpha^(k-1) - 1)(theta^(k) - theta^(k-1)) / alpha^(k)``
  with ``alpha^(k) = (1 + sqrt(4 alpha^(k-1)^2 + 1)) / 2``. With ``nesterov=False``,
  ``theta_hat = theta``.
* Adaptive restart (``nesterov_restart``, off in the paper): when the mean policy's objective
  rose from ``theta^(k-2)`` to ``theta^(k-1)`` (both scored with this iteration's ``lam``), the
  momentum is reset before the update (O'Donoghue & Candes, "Adaptive restart for accelerated
  gradient schemes", 2015). The trainer decides; ``PI2.tell(..., restart=True)`` applies it.
* Penalty: ``P^lam(rho) = lam (rho_min - rho)^3`` for ``rho < rho_min``, else 0.
* ``theta`` has one row per applied input, ``T`` rows: ``k_t = sum_{t' <= t} theta_t'``
  for ``t = 0..T-1`` (a ``theta_T`` would act on no input). ``theta^(0) = 0``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields, replace

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True)
class PI2Config:
    """Hyperparameters of Algorithm 1 (see the module symbol table)."""

    iterations: int = 50
    samples: int = 100
    elite: float = 80.0
    h: float = 10.0
    cov_init: float = 2e-4
    cov_min: float = 2e-7
    lam_schedule: str = "log"
    lam_start: float = 2.0
    lam_end: float = 1e4
    nesterov: bool = True
    nesterov_restart: bool = False
    cov_center: str = "new"
    sample_cov: str = "current"

    def __post_init__(self):
        def bad(key, expected):
            raise ConfigError(f"pi2.{key} = {getattr(self, key)!r}: expected {expected}")

        for key in ("iterations", "samples"):
            v = getattr(self, key)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
                bad(key, "an integer >= 1")
        if self.samples < 2:
            bad("samples", "at least 2 samples")

        def real(key):            # a number, not a bool nor a string such as --set elite=abc
            v = getattr(self, key)
            return (isinstance(v, (int, float, np.integer, np.floating))
                    and not isinstance(v, bool) and math.isfinite(v))

        if not (real("elite") and 0 < self.elite <= 100):
            bad("elite", "a percentage in (0, 100]")
        for key in ("h", "cov_init", "lam_start", "lam_end"):
            if not (real(key) and getattr(self, key) > 0):
                bad(key, "a finite number > 0")
        if not (real("cov_min") and self.cov_min >= 0):
            bad("cov_min", "a finite number >= 0")
        if self.lam_schedule not in ("log", "linear"):
            bad("lam_schedule", "'log' or 'linear'")
        if not isinstance(self.nesterov, bool):
            bad("nesterov", "true or false")
        if not isinstance(self.nesterov_restart, bool):
            bad("nesterov_restart", "true or false")
        if self.cov_center not in ("new", "old"):
            bad("cov_center", "'new' or 'old'")
        if self.sample_cov not in ("current", "initial"):
            bad("sample_cov", "'current' or 'initial'")

    def with_overrides(self, **overrides) -> "PI2Config":
        """A copy with some fields replaced; unknown names raise ``ConfigError``."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ConfigError(f"unknown PI2 setting(s) {unknown}; known: {sorted(names)}")
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})

    def lam_values(self) -> np.ndarray:
        """``lam`` of iterations ``1..K``: log- or linearly spaced from start to end."""
        K = self.iterations
        if self.lam_schedule == "log":
            return np.geomspace(self.lam_start, self.lam_end, K)
        return np.linspace(self.lam_start, self.lam_end, K)


def penalty(rho, rho_min: float, lam: float) -> np.ndarray:
    """Cubic penalty ``P^lam(rho) = lam (rho_min - rho)^3`` where ``rho < rho_min``, else 0."""
    rho = np.asarray(rho, dtype=float)
    gap = np.maximum(rho_min - rho, 0.0)
    return lam * gap ** 3


def weights(J, h: float = 10.0, elite: float = 80.0) -> np.ndarray:
    """Normalised exponential weights of the samples (best sample heaviest).

    .. math:: w_i = \\frac{e^{-\\bar J_i}}{\\sum_j e^{-\\bar J_j}}, \\qquad
              \\bar J_i = h \\frac{J_i - J_{\\min}}{J_\\epsilon - J_{\\min}}

    ``J_eps`` is the ``elite``-th percentile of the finite costs. Adding a constant to every
    ``J`` leaves the weights unchanged; so does multiplying them by a positive factor.

    Parameters
    ----------
    J : (N,) array
    h : float
    elite : float
        Percentile in (0, 100].

    Returns
    -------
    (N,) array of weights summing to one; non-finite costs get 0.
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 1 or J.size == 0:
        raise ValueError(f"costs must be a non-empty 1-D array, got shape {J.shape}")
    finite = np.isfinite(J)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        if bad.size == J.size:
            raise ValueError("every sample's objective is NaN or infinite")
        warnings.warn(f"PI2: samples {bad.tolist()} have a non-finite objective and get weight 0",
                      RuntimeWarning, stacklevel=2)
    Jf = J[finite]
    j_min = Jf.min()
    denom = np.percentile(Jf, elite) - j_min
    if not denom > 0:
        denom = Jf.max() - j_min
    w = np.zeros_like(J)
    if denom > 0:
        w[finite] = np.exp(-h * (Jf - j_min) / denom)
    else:
        w[finite] = 1.0
    return w / w.sum()


def update(samples: np.ndarray, w: np.ndarray, center: np.ndarray | None, cov_min: np.ndarray):
    """Weighted-average update of the mean and the per-step covariance (Eq. PI2paramUpdate).

    .. math:: \\theta_t^{new} = \\sum_i w_i \\tilde\\theta_{t,i}, \\qquad
              C_t^{new} = C_{t,\\min} + \\sum_i w_i (\\tilde\\theta_{t,i} - c_t)
              (\\tilde\\theta_{t,i} - c_t)^T

    Parameters
    ----------
    samples : (N, T, m) array
    w : (N,) array
    center : (T, m) array or None
        ``c_t``; None means the new mean.
    cov_min : (m, m) or (T, m, m) array

    Returns
    -------
    theta : (T, m) array
    cov : (T, m, m) array
    """
    theta = np.tensordot(w, samples, axes=1)
    d = samples - (theta if center is None else center)
    dw = (np.sqrt(w)[:, None, None] * d).transpose(1, 0, 2)          # (T, N, m)
    cov = cov_min + np.matmul(dw.transpose(0, 2, 1), dw)
    return theta, cov


def nesterov_alpha(alpha_prev: float) -> float:
    """``alpha^(k) = (1 + sqrt(4 alpha^(k-1)^2 + 1)) / 2``."""
    return (1.0 + math.sqrt(4.0 * alpha_prev * alpha_prev + 1.0)) / 2.0


def _sqrt_cov(cov: np.ndarray) -> np.ndarray:
    """A factor ``L`` with ``L L^T = cov`` per step (Cholesky; eigen-decomposition if singular)."""
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        vals, vecs = np.linalg.eigh(cov)
        return vecs * np.sqrt(np.clip(vals, 0.0, None))[..., None, :]


class PI2:
    """The stateful loop around ``weights`` and ``update``: ask for samples, tell costs.

    Parameters
    ----------
    theta0 : (T, m) array
        Initial mean (zeros in the paper).
    config : PI2Config
    rng : numpy.random.Generator
        Source of the parameter samples.
    """

    def __init__(self, theta0: np.ndarray, config: PI2Config, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.theta = np.array(theta0, dtype=float)
        T, m = self.theta.shape
        self.theta_hat = self.theta.copy()
        self.cov = np.broadcast_to(config.cov_init * np.eye(m), (T, m, m)).copy()
        self._L0 = np.sqrt(config.cov_init) * np.broadcast_to(np.eye(m), (T, m, m))
        self.cov_min = config.cov_min * np.eye(m)
        self.alpha = 1.0
        self.restarts = 0
        self.k = 0                                   # iterations told so far
        self._lam = config.lam_values()

    @property
    def done(self) -> bool:
        return self.k >= self.config.iterations

    @property
    def lam(self) -> float:
        """Penalty weight of the next iteration ``k + 1``."""
        return float(self._lam[min(self.k, len(self._lam) - 1)])

    def ask(self) -> np.ndarray:
        """Sample ``N`` parameter sets around ``theta_hat`` with the current covariance."""
        N = self.config.samples
        T, m = self.theta.shape
        L = self._L0 if self.config.sample_cov == "initial" else _sqrt_cov(self.cov)
        z = self.rng.standard_normal((N, T, m))
        return self.theta_hat + np.matmul(L, z.transpose(1, 2, 0)).transpose(2, 0, 1)

    def tell(self, samples: np.ndarray, J: np.ndarray, *, restart: bool = False) -> np.ndarray:
        """Update from the samples of ``ask`` and their objectives; return the weights.

        ``restart=True`` resets the Nesterov sequence (``alpha = 1``) before the update, so no
        momentum is added this iteration (adaptive restart, O'Donoghue & Candes 2015).
        """
        N = self.config.samples
        if samples.shape != (N,) + self.theta.shape or np.shape(J) != (N,):
            raise ValueError(f"tell expects samples {(N,) + self.theta.shape} and J ({N},), got "
                             f"{samples.shape} and {np.shape(J)}")
        w = weights(J, self.config.h, self.config.elite)
        center = None if self.config.cov_center == "new" else self.theta_hat
        theta_new, self.cov = update(samples, w, center, self.cov_min)
        if restart:
            self.alpha = 1.0
            self.restarts += 1
        if self.config.nesterov:
            alpha_new = nesterov_alpha(self.alpha)
            self.theta_hat = theta_new + (self.alpha - 1.0) * (theta_new - self.theta) / alpha_new
            self.alpha = alpha_new
        else:
            self.theta_hat = theta_new
        self.theta = theta_new
        self.k += 1
        return w

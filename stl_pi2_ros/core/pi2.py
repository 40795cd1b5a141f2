"""PI^2 policy improvement as in Algorithm 1 of the paper, written ask/tell.

Symbols
-------
=====================  ==============  ========================================================
paper                  code            meaning
=====================  ==============  ========================================================
``theta_t^(k)``        ``theta``       mean parameters after iteration ``k``, ``(T, m)``
``hat theta_t^(k)``    ``theta_hat``   Nesterov point the next samples are drawn around
``tilde theta_t,i``    ``samples``     sampled parameters, ``(N, T, m)``
``C_t^(k)``            ``cov``         per-step sampling covariance, ``(T, m, m)`` (block
                                       diagonal, ``(T, 2, 2)`` per robot, with ``per_robot``)
``C_t,min``            ``cov_min``     covariance floor added at every update
``N``                  ``samples``     samples per iteration
``K``                  ``iterations``  iterations
``J_i``                ``J``           objective ``C(tau_i) + P^lam(rho_i)``, ``(N,)``
``lam``                ``lam``         penalty weight, scheduled over the iterations
``rho_min``            ``rho_min``     required robustness
``eps``                ``elite``       percentile (in %) giving ``J_eps``
``h``                  ``h``           range of the normalised costs (10)
``w_i``                ``w``           sample weights, ``(N,)``, summing to one
``alpha^(k)``          ``alpha``       Nesterov sequence, ``alpha^(0) = 1``
=====================  ==============  ========================================================

Decisions (docs/decisions.md)
-----------------------------
* Weights (§2): ``w_i ∝ exp(-h (J_i - J_min) / (J_eps - J_min))``, so the best sample
  gets the largest weight. If ``J_eps == J_min`` (ties, common with the time cost), the
  denominator falls back to ``J_max - J_min``; if all finite costs are equal the weights are
  uniform.
* NaN policy (§15): a sample whose objective is NaN or infinite gets weight 0 and a
  ``RuntimeWarning`` names its indices; if no sample is finite, ``ValueError`` is raised.
* Sampling (§3): samples are drawn around ``theta_hat`` with the *current* covariance
  ``C_t^(k-1)`` (``sample_cov='current'``). ``'initial'`` samples with ``C_t^(0)`` as
  Algorithm 1 literally writes, which makes the adaptation dead code (and ends worse).
* Covariance centre: ``cov_center='new'`` (default) centres the update on the new mean
  ``theta^(k)``; ``'old'`` on the point the samples were drawn around (``theta_hat^(k-1)``).
* Nesterov (§13): ``theta_hat^(k) = theta^(k) + (alpha^(k-1) - 1)(theta^(k) - theta^(k-1)) /
  alpha^(k)`` with ``alpha^(k) = (1 + sqrt(4 alpha^(k-1)^2 + 1)) / 2``. With ``nesterov=False``,
  ``theta_hat = theta``.
* Adaptive restart (``nesterov_restart``, off in the paper): when the mean policy's objective
  rose from ``theta^(k-2)`` to ``theta^(k-1)`` (both scored with this iteration's ``lam``), the
  momentum is reset before the update (O'Donoghue & Candes, "Adaptive restart for accelerated
  gradient schemes", 2015). The trainer decides; ``PI2.tell(..., restart=True)`` applies it.
* Covariance structure: ``cov_structure='full'`` (the paper) adapts one ``(m, m)`` covariance
  per step; ``'per_robot'`` keeps one ``(2, 2)`` block per robot (``Exploration``), each sampled
  from its own stream, which is what lets every robot learn its own ``theta_i`` given only the
  ``N`` weights (the decentralised graph). The mean update is the same either way; only the
  cross-robot covariance entries are dropped.
* Penalty: ``P^lam(rho) = lam (rho_min - rho)^3`` for ``rho < rho_min``, else 0.
* Beyond the paper, each off by default (``costtogo``, ``adapt``): ``weighting: per_step`` gives
  weights ``w (N, T)`` per time step from a cost-to-go (Remark 2); ``temperature: ess`` sets ``h``
  for an ``ess_target`` share of ``N``; ``lam_schedule: dual`` drives ``lam`` by the constraint;
  ``funnel_adapt: shift`` slides the funnels (the ``Trainer`` applies it).
* Speed: ``Exploration.ask`` (``theta_hat + L z``, written where the caller asks: the rows
  of a batch) and the covariance of ``update`` are compiled kernels that sum in the order,
  and with the one rounding per term, of the BLAS products they replace, so seeded runs keep
  their bits; ``update_reference`` is the plain numpy update they are tested against. The
  standard normals stay numpy's (``rng.standard_normal(out=...)``, the numbers of the shaped
  call), the larger part of a step.
* ``theta`` has one row per applied input, ``T`` rows: ``k_t = sum_{t' <= t} theta_t'``
  for ``t = 0..T-1`` (a ``theta_T`` would act on no input). ``theta^(0) = 0``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields, replace

import numpy as np

from ..errors import ConfigError, ShapeError
from ..kernels.jit import fma, kernel
from .normals import Prefetch
from .options import (PI2_OPTIONS, CovCenter, CovStructure, FunnelAdapt, LamSchedule,
                      SampleCov, Temperature, TrainUnder, Weighting)


@dataclass(frozen=True)
class PI2Config:
    """Hyperparameters of Algorithm 1 (see the module symbol table)."""

    iterations: int = 50
    samples: int = 100
    elite: float = 80.0
    h: float = 10.0
    cov_init: float = 2e-4
    cov_min: float = 2e-7
    lam_schedule: LamSchedule = LamSchedule.LOG
    lam_start: float = 2.0
    lam_end: float = 1e4
    nesterov: bool = True
    nesterov_restart: bool = False
    cov_center: CovCenter = CovCenter.NEW
    sample_cov: SampleCov = SampleCov.CURRENT
    cov_structure: CovStructure = CovStructure.FULL
    # beyond the paper (docs/scenarios.md); the defaults are the paper's method
    weighting: Weighting = Weighting.TRAJECTORY
    temperature: Temperature = Temperature.FIXED
    ess_target: float = 0.2
    lam_step: float = 0.5
    lam_min: float = 1e-2
    lam_max: float = 1e8
    lam_margin: float = 0.0
    funnel_adapt: FunnelAdapt = FunnelAdapt.OFF
    funnel_step: float = 0.05
    funnel_max: float = 0.5
    # deployment (issue #16; core.conditions): the conditions the rollouts run under, and a
    # chance constraint on the robustness of risk_draws rollouts per sample
    train_under: TrainUnder = TrainUnder.NOMINAL
    risk_draws: int = 1
    risk_quantile: float = 0.05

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
        if not isinstance(self.nesterov, bool):
            bad("nesterov", "true or false")
        if not isinstance(self.nesterov_restart, bool):
            bad("nesterov_restart", "true or false")
        for key, option in PI2_OPTIONS.items():       # a str becomes its member (core/options)
            object.__setattr__(self, key, option.parse(getattr(self, key), f"pi2.{key}"))
        if (self.weighting is Weighting.PER_ROBOT
                and self.cov_structure is not CovStructure.PER_ROBOT):
            raise ConfigError(f"pi2.weighting = 'per_robot' updates each robot's block with its "
                              f"own weights: it needs pi2.cov_structure = 'per_robot', got "
                              f"{self.cov_structure!r}")
        v = self.risk_draws
        if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
            raise ConfigError(f"pi2.risk.draws = {v!r}: expected an integer >= 1")
        v = self.risk_quantile
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                math.isfinite(v) and 0 <= v <= 1):
            raise ConfigError(f"pi2.risk.quantile = {v!r}: expected a probability in [0, 1]")
        if self.risk_draws > 1 and self.weighting is not Weighting.TRAJECTORY:
            raise ConfigError(f"pi2.risk.draws = {self.risk_draws} scores each sample by its "
                              f"draws together: it needs pi2.weighting = 'trajectory', not "
                              f"{self.weighting!r}")

        def number(key, ok, expected):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v)
                                                                              and ok(v)):
                bad(key, expected)

        number("ess_target", lambda v: 0 < v <= 1, "a share of the samples in (0, 1]")
        number("lam_step", lambda v: v > 0, "a finite number > 0")
        number("lam_min", lambda v: v > 0, "a finite number > 0")
        number("lam_max", lambda v: v >= self.lam_min, "a finite number >= lam_min")
        number("lam_margin", lambda v: v >= 0, "a finite number >= 0")
        number("funnel_step", lambda v: 0 < v <= 1, "a fraction of the funnel width in (0, 1]")
        number("funnel_max", lambda v: 0 <= v < 10, "a fraction of the funnel width in [0, 10)")

    def with_overrides(self, **overrides) -> "PI2Config":
        """A copy with some fields replaced; unknown names raise ``ConfigError``."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ConfigError(f"unknown PI2 setting(s) {unknown}; known: {sorted(names)}")
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})

    def lam_values(self) -> np.ndarray:
        """``lam`` of iterations ``1..K``: log- or linearly spaced from start to end.

        ``dual``: ``lam_start`` throughout, to be replaced iteration by iteration (``adapt``).
        """
        K = self.iterations
        if self.lam_schedule is LamSchedule.DUAL:
            return np.full(K, float(self.lam_start))
        if self.lam_schedule is LamSchedule.LOG:
            return np.geomspace(self.lam_start, self.lam_end, K)
        return np.linspace(self.lam_start, self.lam_end, K)


#: settings of ``train_under``: the rollouts of training run as the scenario says, or under
#: its ``deployment:`` conditions (start offsets, noise and latency drawn per rollout)
TRAIN_UNDER = tuple(TrainUnder.choices())


def risk_scores(C: np.ndarray, rho: np.ndarray, draws: int, q: float):
    """Each sample's cost and robustness from its ``draws`` rollouts (a chance constraint).

    ``C, rho (N * draws,)``, sample ``i``'s draws in rows ``i * draws .. (i + 1) * draws - 1``.
    Returns ``(N,)`` arrays: the mean cost ``C_i = (1/D) sum_j C_ij`` and the ``q``-quantile of
    the robustness, ``rho_i = Q_q(rho_i1..rho_iD)`` (numpy's ``linear`` rule: the order
    statistics ``r_(0) <= ... <= r_(D-1)`` interpolated at ``(D - 1) q``), so that
    ``rho_i >= rho_min`` says about a share ``1 - q`` of the draws meets ``rho_min``. With one
    draw they are the rollout's own values (no arithmetic: the bits of training without risk).
    """
    if draws == 1:
        return C, rho
    N = C.shape[0] // draws
    return (C.reshape(N, draws).mean(axis=1),
            np.quantile(rho.reshape(N, draws), q, axis=1))


def penalty(rho, rho_min: float, lam: float) -> np.ndarray:
    """Cubic penalty ``P^lam(rho) = lam (rho_min - rho)^3`` where ``rho < rho_min``, else 0."""
    rho = np.asarray(rho, dtype=float)
    gap = np.maximum(rho_min - rho, 0.0)
    return lam * gap ** 3


def weights(J, h: float = 10.0, elite: float = 80.0) -> np.ndarray:
    r"""Normalised exponential weights of the samples (best sample heaviest).

    .. math:: w_i = \frac{e^{-\bar J_i}}{\sum_j e^{-\bar J_j}}, \qquad
              \bar J_i = h \frac{J_i - J_{\min}}{J_\epsilon - J_{\min}}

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


def weighted_mean(samples: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``theta_t = sum_i w_i tilde theta_{t,i}`` (``w (N,)``), or ``sum_i w_{i,t} ...`` (N, T).

    One numpy call (BLAS for ``w (N,)``: its summation order, so the last bits, depends on the
    memory layout of ``samples``), shared by ``update`` and ``update_reference``.
    """
    if w.ndim == 2:
        return np.einsum("nt,ntm->tm", w, samples)
    return np.tensordot(w, samples, axes=1)


def update_reference(samples: np.ndarray, w: np.ndarray, center: np.ndarray | None,
                     cov_min: np.ndarray):
    """``update`` in plain numpy: the slow, obvious version the kernel is tested against."""
    theta = weighted_mean(samples, w)
    sw = np.sqrt(w)[:, :, None] if w.ndim == 2 else np.sqrt(w)[:, None, None]
    d = samples - (theta if center is None else center)
    dw = (sw * d).transpose(1, 0, 2)                                  # (T, N, m)
    cov = cov_min + np.matmul(dw.transpose(0, 2, 1), dw)
    return theta, cov


#: steps the scatter kernel sums at once: its innermost loop runs along them (vectorised)
_STEP_BLOCK = 64

# The two kernels are serial: each takes 1-4 ms, and on the shared 2-core machine a parallel
# version lost more waiting for a descheduled worker thread than it gained (docs/performance.md;
# remeasured 2026-12-17 for the sample kernel: a parallel one was 4 % faster alone and no
# faster in a training, 6 alternating pairs)


@kernel
def _scatter_kernel(samples, sw, center, cov_min, cov):
    # cov_t = cov_min_t + sum_i (sw_it d_it)(sw_it d_it)^T, d_it = samples_it - center_t, summed
    # over i in order with one rounding per term: the bits of update_reference's batched
    # product (BLAS's kernels accumulate with FMAs); symmetric by construction
    N, T, m = samples.shape
    S = _STEP_BLOCK
    for blk in range((T + S - 1) // S):
        t0 = blk * S
        nt = min(S, T - t0)
        dw = np.empty((m, S))
        acc = np.zeros((m, m, S))
        for i in range(N):
            for j in range(nt):
                for a in range(m):
                    dw[a, j] = sw[i, t0 + j] * (samples[i, t0 + j, a] - center[t0 + j, a])
            for a in range(m):
                for b in range(a + 1):
                    for j in range(nt):
                        acc[a, b, j] = fma(dw[a, j], dw[b, j], acc[a, b, j])
        for j in range(nt):
            t = t0 + j
            for a in range(m):
                for b in range(a + 1):
                    cov[t, a, b] = cov_min[t, a, b] + acc[a, b, j]
                    cov[t, b, a] = cov_min[t, b, a] + acc[a, b, j]


def update(samples: np.ndarray, w: np.ndarray, center: np.ndarray | None, cov_min: np.ndarray):
    r"""Weighted-average update of the mean and the per-step covariance (Eq. PI2paramUpdate).

    .. math:: \theta_t^{new} = \sum_i w_i \tilde\theta_{t,i}, \qquad
              C_t^{new} = C_{t,\min} + \sum_i w_i (\tilde\theta_{t,i} - c_t)
              (\tilde\theta_{t,i} - c_t)^T

    The mean is ``weighted_mean``; the scatter a compiled kernel (``_scatter_kernel``),
    equal to ``update_reference`` (bit for bit where BLAS accumulates with FMAs).

    Parameters
    ----------
    samples : (N, T, m) array
    w : (N,) array, or (N, T) for one set of weights per time step (``weighting: per_step``):
        then ``theta_t = sum_i w_{i,t} tilde theta_{t,i}`` and the covariance likewise
    center : (T, m) array or None
        ``c_t``; None means the new mean.
    cov_min : (m, m) or (T, m, m) array

    Returns
    -------
    theta : (T, m) array
    cov : (T, m, m) array
    """
    samples = np.asarray(samples, dtype=float)
    w = np.asarray(w, dtype=float)
    N, T, m = samples.shape
    theta = weighted_mean(samples, w)
    sw = np.sqrt(w)
    if sw.ndim == 1:
        sw = np.broadcast_to(sw[:, None], (N, T))
    c = theta if center is None else np.broadcast_to(np.asarray(center, dtype=float), (T, m))
    cov = np.empty((T, m, m))
    _scatter_kernel(samples, sw, c, np.broadcast_to(np.asarray(cov_min, dtype=float), (T, m, m)),
                    cov)
    return theta, cov


def nesterov_alpha(alpha_prev: float) -> float:
    """``alpha^(k) = (1 + sqrt(4 alpha^(k-1)^2 + 1)) / 2``."""
    return (1.0 + math.sqrt(4.0 * alpha_prev * alpha_prev + 1.0)) / 2.0


def nesterov_step(theta_new: np.ndarray, theta_old: np.ndarray, alpha: float, *,
                  restart: bool, nesterov: bool) -> tuple[np.ndarray, float]:
    r"""The point the next samples are drawn around, and the next ``alpha``, after an update.

    .. math:: \hat\theta^{(k)} = \theta^{(k)} + \frac{\alpha^{(k-1)} - 1}{\alpha^{(k)}}
              (\theta^{(k)} - \theta^{(k-1)})

    with ``alpha^(k-1) = 1`` on a restart; without Nesterov ``hat theta = theta`` and ``alpha``
    stays. The one formula of ``Exploration.apply`` and of a block rebuilt from its reports
    (``decentral.BlockCopies``), so both give the same bits.

    Returns
    -------
    theta_hat : (T, d) array
    alpha : float
    """
    if restart:
        alpha = 1.0
    if not nesterov:
        return theta_new, alpha
    alpha_new = nesterov_alpha(alpha)
    return theta_new + (alpha - 1.0) * (theta_new - theta_old) / alpha_new, alpha_new


def _sqrt_cov(cov: np.ndarray) -> tuple[np.ndarray, bool]:
    """A factor ``L`` with ``L L^T = cov`` per step, and whether it is lower triangular.

    Cholesky (lower triangular, exact zeros above the diagonal); an eigen-decomposition
    (full) if some ``cov_t`` is singular.
    """
    try:
        return np.linalg.cholesky(cov), True
    except np.linalg.LinAlgError:
        vals, vecs = np.linalg.eigh(cov)
        return vecs * np.sqrt(np.clip(vals, 0.0, None))[..., None, :], False


@kernel
def _sample_kernel(L, lower, z, theta_hat, out):
    # out_it = theta_hat_t + L_t z_it summed over k in order with one rounding per term: the
    # bits of numpy's batched matmul (BLAS's kernels accumulate with FMAs). With a
    # lower-triangular L the exact zeros above the diagonal are skipped: adding +-0 to the
    # sum leaves it as it is
    N, T, d = z.shape
    for i in range(N):
        for t in range(T):
            for a in range(d):
                acc = 0.0
                for k in range(a + 1 if lower else d):
                    acc = fma(L[t, a, k], z[i, t, k], acc)
                out[i, t, a] = theta_hat[t, a] + acc


class Exploration:
    """Mean, covariance, Nesterov point and sampler of one block of ``theta``'s columns.

    With ``cov_structure: full`` there is one block holding all ``m`` input columns; with
    ``per_robot`` one block per robot (its two columns), each with its own random stream, so
    that a robot's controller can own its block: given the sample weights ``w`` (computed from
    the whole batch), ``apply`` is all a block needs to update itself. The update is separable
    over blocks because the weighted mean and the weighted scatter of Eq. (PI2paramUpdate) act
    on each column block independently; only the off-block covariance entries are dropped.

    Parameters
    ----------
    theta0 : (T, d) array
    config : PI2Config
    rng : numpy.random.Generator
        Source of this block's parameter samples.
    """

    def __init__(self, theta0: np.ndarray, config: PI2Config, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.theta = np.array(theta0, dtype=float)
        T, d = self.theta.shape
        self.theta_hat = self.theta.copy()
        self.cov = np.broadcast_to(config.cov_init * np.eye(d), (T, d, d)).copy()
        self._L0 = np.sqrt(config.cov_init) * np.broadcast_to(np.eye(d), (T, d, d))
        self.cov_min = config.cov_min * np.eye(d)
        self.alpha = 1.0
        self._z = None                  # buffer of the standard normals, (N, T, d)

    def normals_buffer(self, N: int) -> np.ndarray:
        """The ``(N, T, d)`` array ``ask`` draws its standard normals into."""
        if self._z is None or self._z.shape[0] != N:
            self._z = np.empty((N,) + self.theta.shape)
        return self._z

    def ask(self, N: int, *, out: np.ndarray | None = None,
            z: np.ndarray | None = None) -> np.ndarray:
        r"""``N`` samples ``(N, T, d)`` around ``theta_hat`` with the current covariance.

        .. math:: \tilde\theta_{t,i} = \hat\theta_t + L_t z_{t,i}, \qquad
                  L_t L_t^T = C_t, \quad z = \mathtt{rng.standard\_normal((N, T, d))}

        Parameters
        ----------
        N : int
        out : (N, T, d) array, optional
            Where to write the samples (may be a strided view, e.g. columns of a batch).
        z : (N, T, d) array, optional
            The standard normals, already drawn from this block's generator (``Prefetch``).

        Returns
        -------
        (N, T, d) array: ``out`` if given.
        """
        T, d = self.theta.shape
        if out is not None and out.shape != (N, T, d):
            raise ShapeError(f"Exploration.ask: out has shape {out.shape}, expected {(N, T, d)}")
        if self.config.sample_cov is SampleCov.INITIAL:
            L, lower = self._L0, True
        else:
            L, lower = _sqrt_cov(self.cov)
        if z is None:
            z = self.rng.standard_normal(out=self.normals_buffer(N))  # those of the shaped call
        elif z.shape != (N, T, d):
            raise ShapeError(f"Exploration.ask: z has shape {z.shape}, expected {(N, T, d)}")
        if out is None:
            out = np.empty((N, T, d))
        _sample_kernel(L, lower, z, self.theta_hat, out)
        return out

    def apply(self, samples: np.ndarray, w: np.ndarray, *, restart: bool = False) -> None:
        """Update mean, covariance and Nesterov point from this block's samples and weights."""
        # one memory layout whoever calls: the summation order of the update, and so its last
        # bits, depends on it (a robot's own samples and a slice of the batch must agree)
        samples = np.ascontiguousarray(samples)
        center = None if self.config.cov_center is CovCenter.NEW else self.theta_hat
        theta_new, self.cov = update(samples, w, center, self.cov_min)
        self.theta_hat, self.alpha = nesterov_step(theta_new, self.theta, self.alpha,
                                                   restart=restart,
                                                   nesterov=self.config.nesterov)
        self.theta = theta_new

    def state(self) -> tuple[dict, dict]:
        """Everything ``apply`` and ``ask`` read, as ``(scalars, arrays)``: ``alpha`` and the
        generator's ``bit_generator.state`` (JSON-able), ``theta``, ``theta_hat`` and ``cov``
        (copies). ``restore`` puts them back; the next ``ask`` then draws the same numbers.
        """
        return ({"alpha": self.alpha, "rng": self.rng.bit_generator.state},
                {"theta": self.theta.copy(), "theta_hat": self.theta_hat.copy(),
                 "cov": self.cov.copy()})

    def restore(self, scalars: dict, arrays: dict) -> None:
        """Put back what ``state`` returned (shapes are checked)."""
        for name in ("theta", "theta_hat"):
            if np.shape(arrays[name]) != self.theta.shape:
                raise ShapeError(f"Exploration.restore: {name} has shape "
                                 f"{np.shape(arrays[name])}, expected {self.theta.shape}")
        if np.shape(arrays["cov"]) != self.cov.shape:
            raise ShapeError(f"Exploration.restore: cov has shape {np.shape(arrays['cov'])}, "
                             f"expected {self.cov.shape}")
        self.theta = np.array(arrays["theta"], dtype=float)
        self.theta_hat = np.array(arrays["theta_hat"], dtype=float)
        self.cov = np.array(arrays["cov"], dtype=float)
        self.alpha = float(scalars["alpha"])
        self.rng.bit_generator.state = scalars["rng"]


class PI2:
    """The stateful loop around ``weights`` and ``update``: ask for samples, tell costs.

    Parameters
    ----------
    theta0 : (T, m) array
        Initial mean (zeros in the paper).
    config : PI2Config
    rng : numpy.random.Generator, or a sequence of them (one per group)
        Source of the parameter samples.
    groups : sequence of column-index sequences, optional
        The exploration blocks (``cov_structure: per_robot``: each robot's input columns).
        None: one block of all ``m`` columns (``full``), with the single ``rng``.
    """

    def __init__(self, theta0: np.ndarray, config: PI2Config, rng, *, groups=None):
        self.config = config
        theta0 = np.array(theta0, dtype=float)
        self.shape = theta0.shape
        T, m = self.shape
        if groups is None:
            groups, rngs = [np.arange(m)], [rng]
        else:
            groups = [np.asarray(g, dtype=np.intp) for g in groups]
            rngs = list(rng)
            if len(rngs) != len(groups):
                raise ValueError(f"{len(groups)} groups need as many generators, got {len(rngs)}")
            if sorted(np.concatenate(groups).tolist()) != list(range(m)):
                raise ValueError(f"groups {[g.tolist() for g in groups]} must partition the "
                                 f"{m} columns of theta")
        self.groups = groups
        # each group as a slice where its columns are adjacent and ascending (robot_columns)
        self._slices = [slice(int(g[0]), int(g[-1]) + 1)
                        if len(g) and np.array_equal(g, np.arange(g[0], g[-1] + 1)) else None
                        for g in groups]
        self.blocks = [Exploration(theta0[:, g], config, r) for g, r in zip(groups, rngs)]
        self.restarts = 0
        self.last_h = config.h                       # temperature of the latest weights
        self.k = 0                                   # iterations told so far
        self._lam = config.lam_values()
        self._prefetching = False
        self._prefetch: Prefetch | None = None

    def prefetch(self, on: bool = True) -> None:
        """Draw each ``ask``'s standard normals ahead, in a background thread (``normals``).

        The samples stay exactly what they would be; off (the default) draws them in ``ask``.
        Turning it off waits for a draw under way.
        """
        self._prefetching = bool(on)
        if not on and self._prefetch is not None:
            self._prefetch.join()
            self._prefetch = None

    def _gather(self, name: str) -> np.ndarray:
        if len(self.blocks) == 1:
            return getattr(self.blocks[0], name)
        out = np.empty(self.shape)
        for g, b in zip(self.groups, self.blocks):
            out[:, g] = getattr(b, name)
        return out

    @property
    def theta(self) -> np.ndarray:
        """Mean ``theta^(k)``, ``(T, m)``."""
        return self._gather("theta")

    @property
    def theta_hat(self) -> np.ndarray:
        """Point the next samples are drawn around, ``(T, m)``."""
        return self._gather("theta_hat")

    @property
    def alpha(self) -> float:
        return self.blocks[0].alpha

    @property
    def cov(self) -> np.ndarray:
        """Per-step covariance ``(T, m, m)``; block diagonal with ``per_robot`` groups."""
        if len(self.blocks) == 1:
            return self.blocks[0].cov
        T, m = self.shape
        out = np.zeros((T, m, m))
        for g, b in zip(self.groups, self.blocks):
            out[:, g[:, None], g[None, :]] = b.cov
        return out

    @cov.setter
    def cov(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=float)
        for g, b in zip(self.groups, self.blocks):
            b.cov = value[:, g[:, None], g[None, :]].copy()

    def scale_cov(self, factor: float) -> None:
        """Scale every block's covariance by ``factor > 0`` (the replanner's refinement)."""
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"scale_cov: factor must be a finite number > 0, got {factor!r}")
        for b in self.blocks:
            b.cov = b.cov * factor

    @property
    def done(self) -> bool:
        return self.k >= self.config.iterations

    @property
    def lam(self) -> float:
        """Penalty weight of the next iteration ``k + 1``."""
        return float(self._lam[min(self.k, len(self._lam) - 1)])

    @lam.setter
    def lam(self, value: float) -> None:
        """Set the next iteration's penalty weight (``lam_schedule: dual``)."""
        self._lam[min(self.k, len(self._lam) - 1)] = float(value)

    def ask(self, *, out: np.ndarray | None = None) -> np.ndarray:
        """Sample ``N`` parameter sets ``(N, T, m)`` around ``theta_hat``, block by block.

        ``out`` ``(N, T, m)``: write the samples there (e.g. the rows of a batch).
        """
        N = self.config.samples
        if out is not None and out.shape != (N,) + self.shape:
            raise ShapeError(f"PI2.ask: out has shape {out.shape}, expected {(N,) + self.shape}")
        ahead, self._prefetch = self._prefetch, None
        zs = [None if ahead is None else ahead.take(i, b.rng, (N,) + b.theta.shape)
              for i, b in enumerate(self.blocks)]
        if len(self.blocks) == 1:
            out = self.blocks[0].ask(N, out=out, z=zs[0])
        else:
            if out is None:
                out = np.empty((N,) + self.shape)
            for g, cols, b, z in zip(self.groups, self._slices, self.blocks, zs):
                if cols is not None:                    # adjacent columns: write in place
                    b.ask(N, out=out[:, :, cols], z=z)
                else:
                    out[:, :, g] = b.ask(N, z=z)
        if self._prefetching:                           # the next ask's, while this one is used
            self._prefetch = Prefetch([b.rng for b in self.blocks],
                                      [(N,) + b.theta.shape for b in self.blocks],
                                      out=[b.normals_buffer(N) for b in self.blocks])
        return out

    def state(self) -> tuple[dict, dict]:
        """The whole PI^2 state as ``(scalars, arrays)``, JSON-able scalars and copies of arrays:
        the counts ``k`` and ``restarts``, the temperature ``last_h``, the penalty schedule
        ``lam`` (a dual schedule rewrites it) and every block's ``Exploration.state`` (arrays
        named ``block<i>.<name>``). A prefetch under way draws from copies of the generators,
        so the states saved are those the next ``ask`` starts from.
        """
        scalars = {"k": self.k, "restarts": self.restarts,
                   "last_h": np.asarray(self.last_h, dtype=float).tolist(), "blocks": []}
        arrays = {"lam": self._lam.copy()}
        for i, b in enumerate(self.blocks):
            sc, ar = b.state()
            scalars["blocks"].append(sc)
            arrays.update({f"block{i}.{k}": v for k, v in ar.items()})
        return scalars, arrays

    def restore(self, scalars: dict, arrays: dict) -> None:
        """Put back what ``state`` returned. A prefetch under way is not used: its generator
        states no longer match (``Prefetch.take``), so the next ``ask`` draws afresh.
        """
        if len(scalars["blocks"]) != len(self.blocks):
            raise ShapeError(f"PI2.restore: {len(scalars['blocks'])} blocks saved, this PI2 has "
                             f"{len(self.blocks)}")
        for i, (b, sc) in enumerate(zip(self.blocks, scalars["blocks"])):
            b.restore(sc, {k: arrays[f"block{i}.{k}"] for k in ("theta", "theta_hat", "cov")})
        self.k, self.restarts = int(scalars["k"]), int(scalars["restarts"])
        h = np.asarray(scalars["last_h"], dtype=float)
        self.last_h = float(h) if h.ndim == 0 else h
        self._lam = np.array(arrays["lam"], dtype=float)

    def weigh(self, J: np.ndarray) -> np.ndarray:
        """The sample weights ``w (N,)`` of objectives ``J``: all a block needs but its samples.

        Per-step objectives ``J (N, T)`` give per-step weights ``w (N, T)``; with
        ``temperature: ess`` the temperature is solved (``adapt.sample_weights``) and kept in
        ``last_h``.
        """
        J = np.asarray(J)
        if J.ndim == 1 and self.config.temperature is Temperature.FIXED:
            return weights(J, self.config.h, self.config.elite)
        from .adapt import sample_weights

        w, self.last_h = sample_weights(J, self.config)
        return w

    def tell(self, samples: np.ndarray, J: np.ndarray, *, restart: bool = False) -> np.ndarray:
        """Update from the samples of ``ask`` and their objectives; return the weights.

        ``restart=True`` resets the Nesterov sequence (``alpha = 1``) before the update, so no
        momentum is added this iteration (adaptive restart, O'Donoghue & Candes 2015).
        """
        N = self.config.samples
        if samples.shape != (N,) + self.shape or np.shape(J) not in ((N,), (N, self.shape[0])):
            raise ValueError(f"tell expects samples {(N,) + self.shape} and J ({N},) or "
                             f"({N}, {self.shape[0]}), got {samples.shape} and {np.shape(J)}")
        w = self.weigh(J)
        self.tell_weights(samples, w, restart=restart)
        return w

    def tell_weights(self, samples: np.ndarray, w: np.ndarray, *, restart: bool = False) -> None:
        """Update every block from already computed weights (what a robot does with its block)."""
        if restart:
            self.restarts += 1
        ws = self.block_weights(w)
        if len(self.blocks) == 1:
            self.blocks[0].apply(samples, ws[0], restart=restart)
        else:
            for g, cols, b, wb in zip(self.groups, self._slices, self.blocks, ws):
                # a slice is a view (apply copies it once); an index array copies in an order
                # that leaves the indexed axis outermost, and apply would copy it again
                b.apply(samples[:, :, g if cols is None else cols], wb, restart=restart)
        self.k += 1

    def block_weights(self, w: np.ndarray) -> list:
        """The weights each block applies: row ``r`` of ``w (R, N)`` for block ``r`` with
        ``weighting: per_robot`` (``credit``), the same ``w`` for every block otherwise.
        """
        w = np.asarray(w, dtype=float)
        if self.config.weighting != "per_robot":
            return [w] * len(self.blocks)
        N = self.config.samples
        if w.shape != (len(self.blocks), N):
            raise ValueError(f"weighting per_robot: expected weights ({len(self.blocks)}, {N}),"
                             f" one row per robot, got {w.shape}")
        return list(w)

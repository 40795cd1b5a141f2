"""Settings that adapt as learning proceeds: the temperature, the penalty weight, the funnels.

Three of the paper's open ideas (its conclusions and Section IV), each off by default and
switched on from the scenario's ``pi2:`` section or with ``--set``:

* ``temperature: ess`` with ``ess_target``: the temperature ``h`` of the sample weights is set
  every iteration so that the weights have a given effective sample size;
* ``lam_schedule: dual`` with ``lam_step``, ``lam_min``, ``lam_max``, ``lam_margin``: the
  penalty weight ``lam`` follows the constraint (a multiplicative dual ascent on
  ``rho >= rho_min``) instead of a fixed schedule;
* ``funnel_adapt: shift`` with ``funnel_step``, ``funnel_max``: each subtask's funnel slides
  down while the mean trajectory meets that subtask, and back up while it does not.

Symbols
-------
====================  ================  ====================================================
maths                 code              meaning
====================  ================  ====================================================
``bar J_i``           ``Jbar``          normalised cost ``(J_i - J_min) / (J_eps - J_min)``
``h``                 ``h``             temperature, ``w_i ∝ exp(-h bar J_i)`` (paper: 10)
``ESS(w)``            ``ess``           effective sample size ``1 / sum_i w_i^2``
``ESS*``              ``ess_target``    target, as a fraction of ``N``
``lam_k``             ``lam``           penalty weight of iteration ``k``
``bar rho_k``         ``rho_mean``      robustness of the noise-free mean trajectory
``eta``               ``lam_step``      log-step of the dual ascent
``delta``             ``lam_margin``    the dual ascent's target above ``rho_min``
``f_i``               ``shift``         funnel shift of subtask ``i``, fraction of its width
``w_i``               (width)           ``rho_max,i - gamma_inf,i`` of the file's funnel
====================  ================  ====================================================
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np

from .funnel import Funnel
from .options import FunnelAdapt, LamSchedule, Temperature

#: largest temperature ``ess_temperature`` returns: at ``h = 1e4`` a sample with ``bar J > 0.01``
#: weighs less than ``e^-100`` of the best, so this is ``h = inf`` for every purpose
H_MAX = 1e4


# ----- weights with a temperature, per trajectory or per time step -------------------------
def normalised_costs(J, elite: float) -> np.ndarray:
    """``bar J = (J - J_min) / (J_eps - J_min)`` per column, with ``pi2.weights``' conventions.

    ``J_eps`` is the ``elite``-th percentile of a column's finite costs; if it equals ``J_min``
    the denominator is ``J_max - J_min``, and if that is 0 too the column is all 0 (uniform
    weights). Non-finite costs give ``+inf`` (weight 0) and a ``RuntimeWarning``.

    Parameters
    ----------
    J : (N,) or (N, T) array
    elite : float
        Percentile in (0, 100].

    Returns
    -------
    array of ``J``'s shape, ``>= 0``.
    """
    J = np.asarray(J, dtype=float)
    flat = J.reshape(J.shape[0], -1)
    finite = np.isfinite(flat)
    if not finite.any(axis=0).all():
        raise ValueError("every sample's objective is NaN or infinite at some step")
    out = np.empty_like(flat)
    clean = finite.all(axis=0)
    if clean.any():
        Jc = flat[:, clean]
        j_min = Jc.min(axis=0)
        denom = np.percentile(Jc, elite, axis=0) - j_min
        denom = np.where(denom > 0, denom, Jc.max(axis=0) - j_min)
        safe = np.where(denom > 0, denom, 1.0)
        out[:, clean] = np.where(denom > 0, (Jc - j_min) / safe, 0.0)
    if not clean.all():
        bad = np.flatnonzero(~finite.all(axis=1))
        warnings.warn(f"PI2: samples {bad.tolist()} have a non-finite objective and get weight 0",
                      RuntimeWarning, stacklevel=2)
        for col in np.flatnonzero(~clean):
            f = finite[:, col]
            Jf = flat[f, col]
            j_min = Jf.min()
            denom = np.percentile(Jf, elite) - j_min
            if not denom > 0:
                denom = Jf.max() - j_min
            out[:, col] = np.inf
            out[f, col] = (Jf - j_min) / denom if denom > 0 else 0.0
    return out.reshape(J.shape)


def tempered_weights(Jbar, h) -> np.ndarray:
    """``w_i ∝ exp(-h bar J_i)`` per column, summing to one; ``bar J = inf`` gets 0.

    ``h`` is a number or one per column (``(T,)`` for ``Jbar (N, T)``).
    """
    Jbar = np.asarray(Jbar, dtype=float)
    e = np.where(np.isinf(Jbar), 0.0, np.exp(-np.asarray(h) * np.where(np.isinf(Jbar), 0.0, Jbar)))
    return e / e.sum(axis=0)


def ess(w) -> np.ndarray:
    """Effective sample size ``1 / sum_i w_i^2`` per column of normalised weights."""
    w = np.asarray(w, dtype=float)
    return 1.0 / np.sum(w * w, axis=0)


def ess_temperature(Jbar, target: float, *, steps: int = 64) -> np.ndarray:
    r"""The temperature at which the weights' ESS equals ``target`` samples, per column.

    .. math:: h^\ast:\quad \mathrm{ESS}(h) = \frac{(\sum_i e^{-h \bar J_i})^2}
              {\sum_i e^{-2 h \bar J_i}} = \mathrm{ESS}^\ast

    ``ESS`` falls monotonically in ``h``: ``d ln ESS / dh = 2 (E_{2h}[bar J] - E_h[bar J])``,
    where ``E_h`` is the mean under the weights of temperature ``h``, and ``E_h`` falls with
    ``h`` (its derivative is minus a variance). It runs from the number of finite costs at
    ``h = 0`` down to the number tied at the minimum as ``h -> inf``. So the root is unique and is
    found by bisection on ``ln h`` (``steps`` halvings of ``[1e-6, H_MAX]``); when the target is
    out of reach the nearer end is returned: ``0`` if ``ESS(0) <= target``, ``H_MAX`` if even
    ``ESS(H_MAX) >= target`` (too many ties at the minimum).

    Parameters
    ----------
    Jbar : (N,) or (N, T) array of normalised costs (``normalised_costs``)
    target : float
        Target ESS in samples, ``1 <= target <= N``.

    Returns
    -------
    float for ``(N,)``, ``(T,)`` array for ``(N, T)``.
    """
    Jbar = np.asarray(Jbar, dtype=float)
    col = Jbar.reshape(Jbar.shape[0], -1)
    lo = np.full(col.shape[1], math.log(1e-6))
    hi = np.full(col.shape[1], math.log(H_MAX))
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        above = ess(tempered_weights(col, np.exp(mid))) > target      # still too many: hotter
        lo = np.where(above, mid, lo)
        hi = np.where(above, hi, mid)
    h = np.exp(0.5 * (lo + hi))
    h = np.where(ess(tempered_weights(col, 0.0)) <= target, 0.0, h)
    h = np.where(ess(tempered_weights(col, H_MAX)) >= target, H_MAX, h)
    return float(h[0]) if Jbar.ndim == 1 else h.reshape(Jbar.shape[1:])


def sample_weights(J, config) -> tuple[np.ndarray, object]:
    """Weights of objectives ``J (N,)`` or per-step ``J (N, T)`` and the temperature used.

    ``temperature: fixed`` uses ``config.h``; ``ess`` solves ``ess_temperature`` per column
    for ``ess_target * N`` samples.
    """
    Jbar = normalised_costs(J, config.elite)
    if config.temperature is Temperature.ESS:
        h = ess_temperature(Jbar, config.ess_target * Jbar.shape[0])
    else:
        h = config.h
    return tempered_weights(Jbar, h), h


# ----- the penalty weight by dual ascent ------------------------------------------------------
def dual_lam(lam: float, rho_mean: float, rho_min: float, *, step: float, lam_min: float,
             lam_max: float, margin: float = 0.0) -> float:
    r"""The next penalty weight of ``lam_schedule: dual``.

    .. math:: z_k = \begin{cases} \mathrm{clip}\big((\rho_{\min} + \delta - \bar\rho_k)
              / \delta, -1, 1\big) & \delta > 0 \\
              \mathrm{sgn}(\rho_{\min} - \bar\rho_k) & \delta = 0 \end{cases}, \qquad
              \lambda_{k+1} = \mathrm{clip}(\lambda_k e^{\eta z_k},
              \lambda_{\min}, \lambda_{\max})

    a dual ascent on the constraint ``bar rho >= rho_min + delta`` (``delta = lam_margin``,
    ``eta = lam_step``) in ``ln lam``, so that ``lam`` stays positive and moves by factors: it
    grows while the mean trajectory misses the target and shrinks while it exceeds it. The step
    is normalised: a full factor ``e^eta`` up whenever the constraint ``rho_min`` itself is
    missed, a full factor down above ``rho_min + 2 delta``, proportional in between (with
    ``delta = 0``, the sign). So ``lam``'s scale never needs tuning: from ``lam_start`` it climbs
    by ``e^eta`` per violating iteration until the penalty bites. (Normalising by the samples'
    robustness spread instead was tried first: that spread is dominated by a few far-off samples,
    so ``lam`` crept up by a few percent per iteration and ended at ~300 on the three robots,
    far too weak.) NaN or ``-inf`` robustness counts as a violation.
    """
    g = rho_min + margin - rho_mean
    if not g < math.inf:                         # NaN or -inf robustness of the mean
        z = 1.0
    elif margin > 0:
        z = min(max(g / margin, -1.0), 1.0)
    else:
        z = float(np.sign(g))
    return float(min(max(lam * math.exp(step * z), lam_min), lam_max))


# ----- funnels that follow the learning ------------------------------------------------------
class FunnelShift:
    r"""``funnel_adapt: shift``: slide each subtask's funnel down while the mean meets it.

    Each subtask ``i`` keeps a shift ``f_i in [0, funnel_max]`` (a fraction of its funnel's width
    ``w_i = rho_max,i - gamma_inf,i`` in the scenario file), 0 at the start. After every iteration
    the mean trajectory's robustness ``bar rho^{phi_i}`` decides:

    .. math:: f_i \leftarrow \mathrm{clip}\big(f_i + s\,\mathrm{sgn}^+(\bar\rho^{\phi_i}
              - \rho_{\min}), 0, f_{\max}\big), \qquad
              \mathrm{sgn}^+(v) = \begin{cases} +1 & v \ge 0 \\ -1 & v < 0 \end{cases}

    with ``s = funnel_step``, and the funnel used by the base law becomes, with
    ``delta_i = f_i w_i``,

    .. math:: \rho_{\max}' = \rho_{\max} - \delta_i, \quad
              \gamma'(t) = \gamma(t) - \delta_i .

    Shifting both edges keeps the width, so ``xi'(rho) = xi(rho + delta_i)``: the law acts as if
    the robustness were ``delta_i`` higher; it asks ``delta_i`` less of a subtask the mean already
    meets and stops pushing the trajectory off the constraint boundary, where the cost-optimal
    trajectory lies (at ``rho = rho_min = gamma_inf`` the file's funnel gives ``S = B``, full
    strength). A subtask the mean misses gets its guidance back step by step. Validity after
    every change: the width is unchanged, so ``rho_max' > gamma_0', gamma_inf'`` still holds
    (``Funnel`` checks it again), and the transform ``S`` is not touched, so its condition
    ``B > beta / xi_c`` holds as before.

    The scenario is rebuilt with ``dataclasses.replace`` (a new ``Model`` with new funnel arrays
    of the same dtypes and shapes), so the compiled kernels are reused, not recompiled.
    """

    def __init__(self, scenario, step: float, max_shift: float):
        self.base = scenario.subtasks
        self.step = float(step)
        self.max_shift = float(max_shift)
        self.shift = np.zeros(len(self.base))

    def funnels(self) -> tuple[Funnel, ...]:
        """The current funnels ``(rho_max - delta_i, gamma_0 - delta_i, gamma_inf - delta_i)``."""
        out = []
        for f, st in zip(self.shift, self.base):
            fn = st.funnel
            d = f * (fn.rho_max - fn.gamma_inf)
            out.append(Funnel(rho_max=fn.rho_max - d, gamma_0=fn.gamma_0 - d,
                              gamma_inf=fn.gamma_inf - d, t_c=fn.t_c))
        return tuple(out)

    def update(self, scenario, sub_rho_mean, rho_min: float):
        """Move the shifts from the mean's subtask robustness ``(M,)``; return the scenario.

        Returns ``scenario`` itself when no shift changed, else a new one with the new funnels.
        """
        sign = np.where(np.asarray(sub_rho_mean) >= rho_min, 1.0, -1.0)
        new = np.clip(self.shift + self.step * sign, 0.0, self.max_shift)
        if np.array_equal(new, self.shift):
            return scenario
        self.shift = new
        subtasks = tuple(replace(st, funnel=f) for st, f in zip(self.base, self.funnels()))
        return replace(scenario, subtasks=subtasks)


class Adaptation:
    """What a ``Trainer`` adapts between iterations, from its ``PI2Config`` (all off: nothing).

    ``after_iteration`` takes the iteration's ``lam`` and the mean trajectory's robustness, sets
    the
    penalty weight of the next iteration in the ``PI2`` (``lam_schedule: dual``) and returns the
    scenario whose base law the next batch uses (``funnel_adapt``). ``state`` is what the history
    records of it.
    """

    def __init__(self, scenario, config):
        self.config = config
        self.funnel = (FunnelShift(scenario, config.funnel_step, config.funnel_max)
                       if config.funnel_adapt is FunnelAdapt.SHIFT else None)

    @property
    def active(self) -> bool:
        return self.funnel is not None or self.config.lam_schedule is LamSchedule.DUAL

    def after_iteration(self, pi2, scenario, *, lam: float, rho_mean: float, sub_rho_mean):
        c = self.config
        if c.lam_schedule is LamSchedule.DUAL and not pi2.done:
            pi2.lam = dual_lam(lam, rho_mean, scenario.rho_min, step=c.lam_step,
                               lam_min=c.lam_min, lam_max=c.lam_max, margin=c.lam_margin)
        if self.funnel is not None:
            scenario = self.funnel.update(scenario, sub_rho_mean, scenario.rho_min)
        return scenario

    def state(self) -> dict:
        return {} if self.funnel is None else {"funnel_shift": self.funnel.shift.tolist()}

    def restore(self, scenario, state: dict):
        """Put back a ``state()``; return the scenario the next batch runs with (``scenario``
        itself, or with the shifted funnels).
        """
        if self.funnel is None:
            return scenario
        shift = np.array(state["funnel_shift"], dtype=float)
        if shift.shape != self.funnel.shift.shape:
            raise ValueError(f"funnel_shift of {shift.shape[0]} subtasks, expected "
                             f"{self.funnel.shift.shape[0]}")
        self.funnel.shift = shift
        if not shift.any():
            return scenario
        subtasks = tuple(replace(st, funnel=f) for st, f in zip(self.funnel.base,
                                                                self.funnel.funnels()))
        return replace(scenario, subtasks=subtasks)

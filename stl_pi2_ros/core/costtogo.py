r"""Cost-to-go of a trajectory: what is left of the robustness and of the cost from step ``t`` on.

Per-time-step PI^2 (the paper's Remark 2, ``weighting: per_step``) weighs the sample ``theta_t,i``
by what it can still change: the part of the objective decided by the remaining trajectory
``tau_[t,T]``. Because ``k_t = sum_{t' <= t} theta_t'``, ``theta_t`` acts on the inputs
``u_t, u_t+1, ...`` and so on the states from ``x_t+1`` on; the prefix ``tau_[0,t)`` is a
consequence of the other parameters only, and is noise for ``theta_t``'s credit.

Symbols
-------
=========================  ==================  ==================================================
maths                      code                meaning
=========================  ==================  ==================================================
``r(s)``                   ``r``               per-sample robustness ``rho^psi(x_s)``, ``s = 0..T``
``[lo, hi]``               ``lo, hi``          outer window of a subtask, sample indices
``[c, e]``                 ``c, e``            inner ``G`` window offsets of ``F G`` (``e = inf``
                                               allowed)
``rho^phi_{>=t}``          ``suffix_...``      robustness of the remaining part ``tau_[t,T]``
``C_{>=t}``                ``cost_to_go``      cost still to come from step ``t`` on
``J_t``                    ``step_objective``  ``C_{>=t} + P^lam(rho^varphi_{>=t})``, ``(..., T)``
=========================  ==================  ==================================================

The robustness of the remaining part
------------------------------------
Every formula of the PPC fragment is an ``F G``: ``G[a,b] psi = F[0,0] G[a,b] psi`` and
``F[a,b] psi = F[a,b] G[0,0] psi``. For ``F[lo,hi] G[c,e] psi`` on a trace ``r(0..T)`` the
inner window of the outer instant ``t1`` is ``I(t1) = [t1 + c, min(t1 + e, T)]``. Its part that
still lies ahead at step ``t`` is ``I_t(t1) = I(t1) ∩ [t, T]``, and

.. math::

    \rho^{\phi}_{\ge t} = \max_{t_1 \in [lo, hi],\ I_t(t_1) \ne \emptyset}\;
                          \min_{s \in I_t(t_1)} r(s),
    \qquad \rho^{\phi}_{\ge t} = +\infty \text{ if no } t_1 \text{ is left.}

In words: what is already past is neutral. An always-obligation only counts the instants still
ahead; an eventually-choice whose whole obligation is past is dropped (the remaining trajectory
can neither earn nor lose it); a subtask with nothing left is vacuous (``+inf``, no penalty).
This gives, with ``tlo = max(lo, t)``,

* ``G[lo,hi] psi``: ``min_{s in [tlo, hi]} r(s)`` (``+inf`` once ``t > hi``);
* ``F[lo,hi] psi``: ``max_{s in [tlo, hi]} r(s)`` (``+inf`` once ``t > hi``);
* ``F[lo,hi] G[c,inf] psi``: ``min_{s in [max(hi + c, t), T]} r(s)``: the always-part never
  expires, it only shortens.

At ``t = 0`` nothing is past, ``I_0 = I`` and the definition is the trajectory robustness of
``Temporal.robustness_from_psi`` (the full-trace semantics also drop instants ``t1`` whose inner
window lies beyond the horizon). The task's is ``min_i rho^{phi_i}_{>=t}``.

Computation, ``O(T)`` per trace: the instants ``t1 >= t - c`` keep their whole inner window, so
they contribute a suffix maximum of the usual inner values ``m(t1)``; for ``t1 < t - c`` the
window ``[t, min(t1 + e, T)]`` only shrinks as ``t1`` falls, so the best is the smallest
admissible ``t1 = max(lo, t - e)``, whose value is a reverse running minimum of ``r``.
``suffix_robustness_reference`` is the loop that the definition reads as, for the tests.

Cost-to-go
----------
* ``energy``, ``C = dt sum_t |u_t|^2``: ``C_{>=t} = dt sum_{s >= t} |u_s|^2``.
* ``time_to_reach``, ``C = dt s*`` with ``s*`` the first sample at which ``rho^psi_j`` reaches
  its level ``min(rho_min, max_s rho^psi_j(s))``. A reaching time is a sum of running costs,
  ``dt`` for every step still short of the goal: ``C = sum_{s < s*} dt``. What remains from
  step ``t`` is the time still to wait, ``C_{>=t} = dt max(s* - t, 0) = max(C - t dt, 0)``: zero
  once the goal is reached, so steps after the reach are judged by the robustness alone.

Both reduce to ``C`` at ``t = 0``.
"""

from __future__ import annotations

import math

import numpy as np

from .stl import Task, Temporal, sliding_min


def _rev_acc(ufunc, a: np.ndarray) -> np.ndarray:
    """``ufunc.accumulate`` from the end along axis 0 (time first: numpy is fast there)."""
    return ufunc.accumulate(a[::-1], axis=0)[::-1]


def _inner_values(rt: np.ndarray, lo: int, hi_e: int, c: int, e: float) -> np.ndarray:
    """``m(t1) = min r[t1 + c : min(t1 + e, T) + 1]`` for ``t1 = lo..hi_e``; time first."""
    T = rt.shape[0] - 1
    if hi_e == lo:                                    # one instant (a G): one window
        end = T if math.isinf(e) else min(lo + int(e), T)
        return np.min(rt[lo + c:end + 1], axis=0)[None]
    if math.isinf(e):
        return _rev_acc(np.minimum, rt)[lo + c:hi_e + c + 1]
    inner = sliding_min(np.moveaxis(rt[lo + c:], 0, -1), int(e) - c + 1)
    return np.moveaxis(inner, -1, 0)[:hi_e - lo + 1]


def fg_suffix_robustness(r, lo: int, hi: int, c: int, e: float) -> np.ndarray:
    """``rho_{>=t}`` of ``F[lo,hi] G[c,e] psi`` for ``t = 0..T`` (module docstring).

    Parameters
    ----------
    r : (..., T+1) array
        Per-sample robustness of ``psi``.
    lo, hi : int
        Outer window, sample indices, ``0 <= lo <= hi <= T``.
    c : int
        Inner window start offset, ``lo + c <= T``.
    e : int or inf
        Inner window end offset, ``e >= c``; ``inf`` runs to the end of the trace.

    Returns
    -------
    (..., T+1) array; ``+inf`` where nothing of the subtask is left.
    """
    rt = np.ascontiguousarray(np.moveaxis(np.asarray(r, dtype=float), -1, 0))   # (T+1, ...)
    T = rt.shape[0] - 1
    col = (-1,) + (1,) * (rt.ndim - 1)
    hi_e = min(hi, T - c)                 # last t1 whose inner window meets the trace
    t = np.arange(T + 1)
    out = np.full(rt.shape, -np.inf)
    left = np.zeros(T + 1, dtype=bool)    # does anything of the subtask lie ahead?
    if hi_e >= lo:
        # instants t1 >= t - c: their whole inner window lies ahead; best is a suffix max of m
        best = _rev_acc(np.maximum, _inner_values(rt, lo, hi_e, c, e))      # max m[j:]
        jA = np.maximum(lo, t - c)
        okA = jA <= hi_e
        out[okA] = best[jA[okA] - lo]
        # instants t1 < t - c whose window [t, min(t1 + e, T)] is not empty: the smallest
        # admissible t1 = max(lo, t - e) has the longest window left, so the largest minimum
        t1b = np.full(T + 1, lo) if math.isinf(e) else np.maximum(lo, t - int(e))
        okB = t1b <= np.minimum(hi_e, t - c - 1)
        if okB.any():
            end = T if math.isinf(e) else min(lo + int(e), T)
            # min r[t : min(t1b + e, T) + 1]: r(t) if t1b = t - e > lo, else min r[t : end + 1]
            run_min = _rev_acc(np.minimum, rt[:end + 1])
            tb = t[okB]
            vals = np.where((t1b[okB] > lo).reshape(col), rt[tb], run_min[np.minimum(tb, end)])
            out[okB] = np.maximum(out[okB], vals)
        left = okA | okB
    out[~left] = np.inf
    return np.moveaxis(out, 0, -1)


def _fg_form(formula: Temporal, dt: float, T: int) -> tuple[int, int, int, float]:
    """The ``F[lo,hi] G[c,e]`` form of any formula of the fragment, in sample indices."""
    lo, hi, clo, chi = formula.window(dt, T)
    if formula.op == "G":
        return 0, 0, lo, float(hi)
    if formula.op == "F":
        return lo, hi, 0, 0.0
    return lo, hi, clo, (math.inf if chi < 0 else float(chi))


def subtask_suffix_robustness(task: Task, rho_psi) -> np.ndarray:
    """``rho^{phi_i}_{>=t}`` of every subtask: ``(..., T+1, M) -> (..., T+1, M)``."""
    rho_psi = np.asarray(rho_psi, dtype=float)
    T = rho_psi.shape[-2] - 1
    out = np.empty(rho_psi.shape)
    for i, s in enumerate(task.subtasks):
        out[..., i] = fg_suffix_robustness(rho_psi[..., i], *_fg_form(s, task.dt, T))
    return out


def suffix_robustness(task: Task, rho_psi) -> np.ndarray:
    """``rho^varphi_{>=t} = min_i rho^{phi_i}_{>=t}``, ``(..., T+1, M) -> (..., T+1)``."""
    return np.min(subtask_suffix_robustness(task, rho_psi), axis=-1)


def suffix_robustness_reference(r, lo: int, hi: int, c: int, e: float) -> np.ndarray:
    """The definition as a loop, ``O(T^3)``, for one trace ``r (T+1,)`` (tests only)."""
    T = len(r) - 1
    out = np.empty(T + 1)
    for t in range(T + 1):
        best = None
        for t1 in range(lo, hi + 1):
            end = T if math.isinf(e) else min(t1 + int(e), T)
            window = [r[s] for s in range(max(t1 + c, t), end + 1)]
            if window:
                v = min(window)
                best = v if best is None else max(best, v)
        out[t] = math.inf if best is None else best
    return out


# ----- cost-to-go --------------------------------------------------------------------------
def energy_to_go(x, u, *, rho_psi, dt, rho_min):
    """``C_{>=t} = dt sum_{s >= t} |u_s|^2`` for ``t = 0..T-1``, shape ``(..., T)``."""
    u = np.asarray(u, dtype=float)
    q = dt * np.sum(u * u, axis=-1)
    return np.cumsum(q[..., ::-1], axis=-1)[..., ::-1]


def time_to_reach_to_go(x, u, *, rho_psi, dt, rho_min, subtask: int = 1):
    """``C_{>=t} = max(C - t dt, 0)``, the time still to wait for the goal, ``(..., T)``."""
    from .costs import time_to_reach

    C = time_to_reach(x, u, rho_psi=rho_psi, dt=dt, rho_min=rho_min, subtask=subtask)
    T = np.shape(u)[-2]
    return np.maximum(np.asarray(C)[..., None] - dt * np.arange(T), 0.0)


#: cost name (``costs.COSTS``) -> its cost-to-go
COSTS_TO_GO = {"energy": energy_to_go, "time_to_reach": time_to_reach_to_go}


def cost_to_go(scenario, x, u, *, rho_psi=None) -> np.ndarray:
    """The scenario's cost-to-go ``C_{>=t}``, ``(..., T)``; ``[..., 0]`` is ``scenario.cost``."""
    if rho_psi is None:
        rho_psi = scenario.task.psi_robustness(x)
    fn = COSTS_TO_GO[scenario.cost_name]
    return fn(x, u, rho_psi=rho_psi, dt=scenario.dt, rho_min=scenario.rho_min,
              **scenario.cost_params)


def step_objective(scenario, x, u, lam: float, *, rho_psi=None) -> np.ndarray:
    """Per-step objective ``J_t = C_{>=t} + P^lam(rho^varphi_{>=t})`` for ``t = 0..T-1``.

    ``J[..., 0]`` is the trajectory objective ``C + P^lam(rho)``.
    """
    from .pi2 import penalty

    if rho_psi is None:
        rho_psi = scenario.task.psi_robustness(x)
    rho_t = suffix_robustness(scenario.task, rho_psi)[..., :-1]
    return cost_to_go(scenario, x, u, rho_psi=rho_psi) + penalty(rho_t, scenario.rho_min, lam)

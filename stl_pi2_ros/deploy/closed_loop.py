"""The simulated deployment with online replanning, in one process (``stl-pi2 evaluate --replan``).

One run is a closed loop of the plant, the controllers and the replanner on simulated time,
step by step (``k = 0..T-1``):

1. **Replanning.** At every ``k`` that is a multiple of the replan period (``k = 0`` included),
   the replanner takes the trace observed so far, the states ``x_0..x_j`` with
   ``j = max(k - d, 0)`` (the latest pose, ``d`` steps old under a latency of ``d`` steps) and
   the commands ``u_0..u_{k-1}`` sent, and hands on a plan that takes effect at ``k + a``
   (``Replanner``). It arrives at step ``k + a``, when the controllers' ``PlanBook`` adopts it
   at the step boundary; its latency is ``a dt``.
2. **Command.** ``u_k = sat(u_hat(x_{max(k - d, 0)}, k) + k_k)`` (``Model.commands``, the
   training rollout's row kernels), ``k_k`` the plan book's feedforward of step ``k``.
3. **Plant.** ``x_{k+1} = x_k + dt (f(x_k) + u_k + w_k)`` (``Model.integrate``), ``w_k`` the
   run's velocity noise.

Without noise, latency, offset and replanning this is the training rollout to the bit (the same
kernels, applied to the same numbers in the same order; the test checks it).
"""

from __future__ import annotations

import numpy as np

from .planbook import PlanBook
from .replan import Replanner
from .timing import seconds_to_ns


def closed_loop(scenario, law, kff: np.ndarray, *, x0: np.ndarray | None = None,
                noise: np.ndarray | None = None, latency_steps: int = 0,
                replanner: Replanner | None = None):
    """One simulated deployment run (module docstring).

    Parameters
    ----------
    scenario : Scenario
    law : BaseLaw
    kff : (T, m) array
        The learned feedforward (plan 0).
    x0 : (n,) array, optional
        The start (default the scenario's).
    noise : (T, n) array, optional
        Velocity noise ``w_k`` (already scaled).
    latency_steps : int
        ``d``: the command of step ``k`` sees the state of step ``max(k - d, 0)``.
    replanner : Replanner, optional
        Replans every ``replanner.period`` steps; None follows the learned plan.

    Returns
    -------
    x : (T + 1, n) array
    u : (T, m) array
    book : PlanBook
        The controllers' plans: ``replans``, ``latency_stats()``.
    """
    s = scenario
    model = s.model
    d = int(latency_steps)
    step_ns = seconds_to_ns(s.dt)
    x = np.empty((s.T + 1, s.n))
    u = np.empty((s.T, s.m))
    x[0] = s.x0 if x0 is None else x0
    book = PlanBook(kff)
    inbox: dict[int, list] = {}                       # step -> plans arriving then
    for k in range(s.T):
        if replanner is not None and k % replanner.period == 0:
            plan = replanner.replan(x[:max(k - d, 0) + 1], u[:k])
            if plan is not None:
                plan.stamp_ns = k * step_ns
                inbox.setdefault(plan.first_step, []).append(plan)
        for plan in inbox.pop(k, ()):
            book.offer(plan)
        kff_k = book.feedforward(k, k * step_ns)
        seen = x[max(k - d, 0)]
        u[k] = model.commands(seen[None], k, kff_k[None], law.code, law.gain)[0]
        w = None if noise is None else noise[k][None]
        x[k + 1] = model.integrate(x[k][None], u[k][None], w)[0]
    return x, u, book

r"""Credit assignment per robot (``weighting: per_robot``): each robot's local objective.

With the global weighting (``trajectory``, the paper) every robot's parameters are updated
with the weights of one objective ``J_i = C(tau_i) + P^lam(rho_i)``: the exploration noise of
all ``R`` robots enters the cost of every sample, so a sample's weight says little about any
single robot's part in it, and the signal a robot gets shrinks as ``R`` grows. The local
objective of robot ``r`` keeps only what ``r`` takes part in (docs/decisions.md §21):

.. math:: J_{r,i} = C_r(\tau_i) + P^{\lambda}(\rho_{r,i}), \qquad
          \rho_{r,i} = \min_{j:\, r \in \mathcal R_j} \rho^{\phi_j}(\tau_i)

* ``R_j`` (``subtask_robots``) is the subtask-to-robot map: the robots whose positions enter
  a predicate of subtask ``j`` with a non-zero weight (``Task.flat.W``). A subtask that
  couples several robots enters the constraint of *each* of them in full: its robustness is
  not split, since ``P^lam`` is a hard-constraint penalty and every participant can violate it.
* ``C_r`` (``cost_shares``) is robot ``r``'s own share of the cost: for ``energy`` its own
  input energy ``dt sum_t |u_{t,r}|^2`` (the shares sum to ``C``); a cost that is a subtask's
  (``time_to_reach``) is carried in full by each robot of that subtask, 0 by the others.
* A robot in no subtask has ``rho_r = +inf`` (no penalty): only its own cost counts.

With one robot ``J_0`` is ``Trainer.objective``'s ``J`` to the bit: the share is the cost
function applied to the same array, and the minimum over every subtask is the task's
robustness (a minimum does not round).

Shapes: ``B`` rollouts, ``R`` robots, ``Mst`` subtasks; ``map`` is ``(Mst, R)`` bool, shares
``(B, R)``, objectives ``(R, B)`` (one row of weights per robot, as ``PI2.tell_weights`` takes).
"""

from __future__ import annotations

import numpy as np

from .costs import COSTS
from .pi2 import penalty


def subtask_robots(flat, n_subtasks: int) -> np.ndarray:
    """The subtask-to-robot map ``(Mst, R)``: robot ``r`` takes part in subtask ``j``.

    Parameters
    ----------
    flat : stl.FlatPredicates
        ``W (P, R)`` and ``sub_start (Mst + 1,)``.
    n_subtasks : int
    """
    W, starts = flat.W, flat.sub_start
    out = np.zeros((n_subtasks, W.shape[1]), dtype=bool)
    for j in range(n_subtasks):
        out[j] = np.any(W[starts[j]:starts[j + 1]] != 0.0, axis=0)
    return out


def cost_shares(scenario, x, u, rho_psi) -> np.ndarray:
    """Each robot's own share ``C_r`` of the scenario's cost, ``(B, R)`` (module docstring).

    ``x (B, T+1, n)``, ``u (B, T, m)``, ``rho_psi (B, T+1, Mst)``.
    """
    s = scenario
    fn = COSTS[s.cost_name][0]
    kw = dict(rho_psi=rho_psi, dt=s.dt, rho_min=s.rho_min, **s.cost_params)
    if s.R == 1:                      # the very call of Scenario.cost: the same bits
        return fn(x, u, **kw)[:, None]
    if s.cost_name == "energy":
        # dt sum_t |u_{t,r}|^2 of every robot in one pass over u (one call per robot on a
        # strided slice took longer than the rollouts at M = 12)
        u = np.asarray(u, dtype=float)
        per_input = (u * u).sum(axis=-2)                        # (B, m): over t, row by row
        return s.dt * per_input.reshape(per_input.shape[:-1] + (s.R, s.m // s.R)).sum(axis=-1)
    # a cost of one subtask: each of its robots carries it in full
    C = fn(x, u, **kw)
    who = s.robot_map[s.cost_params["subtask"] - 1]
    return np.where(who[None, :], C[:, None], 0.0)


def local_robustness(robot_map: np.ndarray, sub: np.ndarray) -> np.ndarray:
    """``rho_r = min_{j: r in R_j} rho^{phi_j}``, ``(B, R)`` from ``sub (B, Mst)``; ``+inf``
    for a robot in no subtask. NaN propagates (as the task's minimum does).
    """
    sub = np.asarray(sub, dtype=float)
    out = np.empty(sub.shape[:-1] + (robot_map.shape[1],))
    for r in range(robot_map.shape[1]):
        cols = np.flatnonzero(robot_map[:, r])
        out[..., r] = np.min(sub[..., cols], axis=-1) if cols.size else np.inf
    return out


def local_objective(scenario, x, u, sub, rho_psi, lam: float) -> np.ndarray:
    """``J_{r,i} = C_r + P^lam(rho_r)`` of the rows of ``x, u``, ``(R, B)``."""
    C_r = cost_shares(scenario, x, u, rho_psi)
    rho_r = local_robustness(scenario.robot_map, sub)
    return (C_r + penalty(rho_r, scenario.rho_min, lam)).T

"""Trajectory costs ``C(tau)`` and their registry.

A cost is a function ``cost(x, u, *, rho_psi, dt, rho_min, **params) -> (...)`` of states
``(..., T+1, n)``, inputs ``(..., T, m)`` and the per-time robustness of the subtasks' ``psi``,
``(..., T+1, M)``. A scenario file names one with ``cost: {name: ..., <params>}``.

Symbols
-------
=========================  =================  =============================================
paper                      code               meaning
=========================  =================  =============================================
``sum_i int u_i^T u_i``    ``energy``         input energy, left Riemann sum ``dt sum_t |u_t|^2``
``argmin_t {...}``         ``time_to_reach``  first time that
                                              ``rho^psi_j(t) >= min(rho_min, max rho^psi_j)``
=========================  =================  =============================================
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import ConfigError


def energy(x, u, *, rho_psi, dt, rho_min):
    r"""Input energy ``sum_t dt * sum_i |u_{t,i}|^2`` (the inputs are held over each step).

    .. math:: C(\tau) = \sum_{i} \int_0^T u_i^T u_i \, dt
              \approx \Delta t \sum_{t=0}^{T-1} \|u_t\|^2
    """
    u = np.asarray(u, dtype=float)
    return dt * np.sum(u * u, axis=(-2, -1))


def time_to_reach(x, u, *, rho_psi, dt, rho_min, subtask: int = 1):
    """First time (s) at which ``rho^{psi_j}`` reaches ``min(rho_min, max_t rho^{psi_j}(t))``.

    ``subtask`` is the 1-based index ``j``. The result is a multiple of ``dt``, so it is
    piecewise constant in the policy parameters (docs/decisions.md §10).
    """
    r = np.asarray(rho_psi)[..., subtask - 1]
    level = np.minimum(rho_min, np.max(r, axis=-1, keepdims=True))
    reached = r >= level
    t = dt * np.argmax(reached, axis=-1).astype(float)
    # a trace with NaN robustness reaches nothing: NaN, not the best time 0
    return np.where(np.isnan(level[..., 0]), np.nan, t)


#: name -> (function, allowed parameter names with their defaults)
COSTS: dict[str, tuple[Callable, dict]] = {
    "energy": (energy, {}),
    "time_to_reach": (time_to_reach, {"subtask": 1}),
}

#: the costs that read ``rho_psi``; the others take ``rho_psi=None`` (a caller that needs only
#: the robustness then skips the per-time robustness: ``Task.evaluate(x, psi=False)``)
READS_PSI = frozenset({"time_to_reach"})


def make_cost(spec: dict, n_subtasks: int):
    """Validate a ``cost`` mapping from a scenario file; return ``(name, params)``."""
    if not isinstance(spec, dict) or "name" not in spec:
        raise ConfigError(f"cost = {spec!r}: expected a mapping with a 'name' key, one of "
                          f"{sorted(COSTS)}")
    name = spec["name"]
    if not isinstance(name, str) or name not in COSTS:
        raise ConfigError(f"cost.name = {name!r}: expected one of {sorted(COSTS)}")
    allowed = COSTS[name][1]
    params = dict(allowed)
    for k, v in spec.items():
        if k == "name":
            continue
        if k not in allowed:
            raise ConfigError(f"cost.{k}: unknown key for cost {name!r}; allowed: "
                              f"{sorted(allowed) or 'none'}")
        params[k] = v
    if "subtask" in params:
        j = params["subtask"]
        if not (isinstance(j, int) and not isinstance(j, bool) and 1 <= j <= n_subtasks):
            raise ConfigError(
                f"cost.subtask = {j!r}: expected a subtask number in 1..{n_subtasks}")
    return name, params

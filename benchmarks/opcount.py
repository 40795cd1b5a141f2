"""Arithmetic per rollout step of the compiled PPC rollout, and what it costs on this machine.

The counts follow the kernels (``control_laws.ppc_cols``, ``saturate_add_cols``,
``dynamics.euler_cols``, the running sum of ``theta`` in ``rollout._rollout_kernel``) for one
state at one step: additions, subtractions and multiplications are ``flops``; divisions, square
roots and ``exp``, ``log``, ``expm1`` are counted apart, as each costs many flops. The
transform ``S`` needs ``expm1`` only where ``xi > xi_c`` (the share of such subtask-steps is
measured on a batch, ``expm1_share``), but the kernel's loop over the rollouts computes it in
every vector lane and selects, so the bound counts every one.

``unit_costs`` times each kind of operation in a tight compiled loop, vectorised as the
rollout's loops are (flops, divisions, square roots, and ``vmath``'s ``exp``, ``log`` and
``expm1``, which the kernel inlines), so ``bound_ns`` is what one core needs per rollout step
if it did nothing but this arithmetic at full speed: no loads, stores, branches or calls.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from stl_pi2_ros.core.stl import LINEAR
from stl_pi2_ros.kernels.vmath import vexp, vexpm1, vlog


def counts(scenario) -> dict[str, float]:
    """Operations per rollout step (one state, one step) of ``scenario``'s PPC rollout."""
    f = scenario.task.flat
    n = scenario.n
    c = {"flops": 0.0, "div": 0.0, "sqrt": 0.0, "exp": 0.0, "log": 0.0, "expm1": 0.0}
    nonzero = (f.W != 0.0).sum(axis=1)
    for j in range(len(f.kind)):
        c["flops"] += 4 * nonzero[j]                         # v += w p, both coordinates
        if f.kind[j] == LINEAR:
            c["flops"] += 4                                  # a . v - r
        else:
            c["flops"] += 4                                  # |v|^2 (3) and h (1)
            c["sqrt"] += 1
            c["div"] += 2                                    # unit vector
        c["flops"] += 6 * nonzero[j]                         # c s w, out += c s w dv (x, y)
    for i in range(len(f.sub_start) - 1):
        P = f.sub_start[i + 1] - f.sub_start[i]
        if P > 1:                                            # smooth min: h - min, sum;
            c["flops"] += 2 * P + 1                          # min - log(sum)
            c["exp"] += P
            c["log"] += 1
            c["div"] += P
        c["flops"] += 1 + 1 + 3                              # rho_max - rho, mix * S, S
        c["div"] += 1                                        # xi
        c["expm1"] += 1                                      # at most; see expm1_share
    c["flops"] += scenario.R * 7                              # saturation: k + u, |u|, scale
    c["sqrt"] += scenario.R
    c["div"] += scenario.R
    c["flops"] += (2 * n * n + n if scenario.model.has_drift else 0)    # Euler: F x + u
    c["flops"] += 2 * n                                                     # x + dt v
    c["flops"] += n                                          # k_t = k_(t-1) + theta_t
    return c


def expm1_share(scenario, x: np.ndarray) -> float:
    """Mean number of ``expm1`` calls per rollout step on the states ``x (B, T+1, n)``."""
    t = np.arange(scenario.T) * scenario.dt
    taken = 0.0
    for s in scenario.subtasks:
        rho, _ = s.formula.psi.smooth(x[:, :-1])
        taken += float(np.mean(s.funnel.xi(rho, t) > s.transform.xi_c))
    return taken


@numba.njit(error_model="numpy")
def _flops(a, b, reps):
    for _ in range(reps):
        for i in range(a.shape[0]):
            a[i] = a[i] * 0.999999 + b[i]          # 2 flops
    return a


@numba.njit(error_model="numpy")
def _div(a, b, reps):
    for _ in range(reps):
        for i in range(a.shape[0]):
            a[i] = b[i] / a[i]
    return a


@numba.njit(error_model="numpy")
def _sqrt(a, reps):
    for _ in range(reps):
        for i in range(a.shape[0]):
            a[i] = np.sqrt(a[i] + 1.0)
    return a


@numba.njit(error_model="numpy")
def _expm1(a, reps):
    for _ in range(reps):
        for i in range(a.shape[0]):
            a[i] = vexpm1(a[i]) * 0.5
    return a


@numba.njit(error_model="numpy")
def _exp(a, reps):
    for _ in range(reps):
        for i in range(a.shape[0]):
            a[i] = vexp(-a[i])
    return a


@numba.njit(error_model="numpy")
def _log(a, reps):
    for _ in range(reps):
        for i in range(a.shape[0]):
            a[i] = vlog(a[i] + 2.0)
    return a


def unit_costs(repeat: int = 5) -> dict[str, float]:
    """Nanoseconds per operation on one core (best of ``repeat``), by kind."""
    L, reps = 256, 4000
    rng = np.random.default_rng(0)

    def best(fn, per_item, *args):
        fn(*[a.copy() if isinstance(a, np.ndarray) else 1 for a in args])      # compile
        ts = []
        for _ in range(repeat):
            fresh = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
            t0 = time.perf_counter()
            fn(*fresh)
            ts.append(time.perf_counter() - t0)
        return min(ts) * 1e9 / (L * reps * per_item)

    a = rng.uniform(0.5, 1.5, L)
    b = rng.uniform(0.5, 1.5, L)
    return {"flops": best(_flops, 2, a, b, reps), "div": best(_div, 1, a, b, reps),
            "sqrt": best(_sqrt, 1, a, reps),
            "expm1": best(_expm1, 1, rng.uniform(0.2, 3, L), reps),
            "exp": best(_exp, 1, a, reps), "log": best(_log, 1, a, reps)}


def bound_ns(count: dict[str, float], cost: dict[str, float]) -> float:
    """Nanoseconds per rollout step on one core for the arithmetic alone."""
    return sum(count[k] * cost[k] for k in count)

"""A learned policy judged under deployment conditions: ``evaluate`` with latency, noise, offsets.

All ``runs`` rollouts go through one call of the compiled rollout of training
(``Model.rollout`` with per-run starts ``x0`` and ``latency``), then one pass of the task's
robustness kernel. The draws come from their own streams (``core.streams``): the noise of the
runs from ``evaluation_rng(seed)`` (the call of the nominal ``evaluate``, so nominal
conditions give its bits), the start offsets from ``evaluation_offset_rng(seed)``.

Infeasible at start
-------------------
A run is *infeasible at start* when its drawn start already violates an always-subtask at
``t = 0``: a subtask ``G[a,b] psi`` whose window holds the sample ``t = 0`` (``a = 0``) with
``rho^psi(x_0) < 0``. No policy can satisfy it, so it is counted in ``infeasible_at_start`` and
left out of every share, quantile and cost statistic (they are over the feasible runs);
``F`` and ``F G`` subtasks are never required at ``t = 0``.

Fields added to ``evaluate``'s (all over the feasible runs): ``conditions``,
``share_rho_min`` (share with ``rho >= rho_min``), ``share_satisfied`` (``rho >= 0``),
``rho_quantiles`` ``{q05, q50, q95}``, ``cost_mean``, ``cost_std``, ``infeasible_at_start``
(how many draws), ``worst_subtask`` (the subtask with ``rho^phi_i < rho_min`` in the most
feasible runs; None if none fails) and ``subtask_failures`` (that count per subtask).
"""

from __future__ import annotations

import numpy as np

from ..core.conditions import Conditions
from ..errors import ConfigError
from ..core.streams import evaluation_offset_rng, evaluation_rng


def nominal_conditions(scenario) -> Conditions:
    """The conditions of the plain ``evaluate``: the scenario's process noise, nothing else."""
    std = [float(v) for v in scenario.noise_std]
    return Conditions(noise_std=std[0] if len(set(std)) == 1 else tuple(std))


def always_at_start(scenario) -> np.ndarray:
    """Indices of the always-subtasks whose window holds ``t = 0`` (``G[0, b]``)."""
    return np.array([i for i, st in enumerate(scenario.subtasks)
                     if st.formula.op == "G" and st.formula.window(scenario.dt, scenario.T)[0] == 0],
                    dtype=np.intp)


def infeasible_at_start(scenario, rho_psi: np.ndarray) -> np.ndarray:
    """Which runs start violating an always-subtask: ``rho^psi_i(x_0) < 0``, ``(runs,)`` bool.

    ``rho_psi (runs, T+1, M)``.
    """
    idx = always_at_start(scenario)
    if idx.size == 0:
        return np.zeros(rho_psi.shape[0], dtype=bool)
    return np.any(rho_psi[:, 0, idx] < 0, axis=1)


def starts(scenario, conditions: Conditions, rng: np.random.Generator, runs: int):
    """Start states ``(runs, n)`` drawn under ``conditions``, or None for the scenario's own."""
    if conditions.start_offset == 0:
        return None
    return scenario.x0 + conditions.offsets(rng, runs, scenario.R)


def evaluate(scenario, theta: np.ndarray, *, base_law=None, runs: int = 30, seed: int = 0,
             trajectories: bool = False, conditions: Conditions | None = None,
             judge=None) -> dict:
    """Run a learned policy ``runs`` times under ``conditions``; its statistics (module doc).

    Parameters
    ----------
    scenario : Scenario
    theta : (T, m) array
    base_law : str or None
    runs, seed : int
    trajectories : bool
        Also return the states ``"x"``, ``(runs, T+1, n)``.
    conditions : Conditions or None
        None: the scenario's process noise alone (``nominal_conditions``), the plain
        ``evaluate`` of before, bit for bit.
    judge : Scenario, optional
        The scenario whose task, cost and ``rho_min`` score the runs (the rollouts are always
        ``scenario``'s: its base law and funnels); the same task over the same steps. A policy
        trained for ``rho_min + delta`` is judged by the scenario it is deployed in.
    """
    if conditions is None:
        conditions = nominal_conditions(scenario)
    d = conditions.check(scenario.dt, scenario.R).latency_steps(scenario.dt)
    law = scenario.law(base_law)
    noise = conditions.noise(evaluation_rng(seed), runs, scenario.T, scenario.R)
    x0 = starts(scenario, conditions, evaluation_offset_rng(seed), runs)
    kff = np.cumsum(np.broadcast_to(theta, (runs,) + theta.shape), axis=1)
    x, u = scenario.model.rollout(kff, noise, law.code, law.gain, x0=x0, latency=d)
    if judge is None:
        judge = scenario
    elif judge.stl != scenario.stl or (judge.T, judge.dt) != (scenario.T, scenario.dt):
        raise ConfigError(f"evaluate: the judging scenario {judge.name!r} has another task or "
                          f"step than {scenario.name!r}")
    rho_psi = judge.task.psi_robustness(x)
    sub = judge.task.subtask_robustness(rho_psi=rho_psi)
    rho = judge.task.robustness(rho_psi=rho_psi)
    C = judge.cost(x, u, rho_psi=rho_psi)
    bad_start = infeasible_at_start(judge, rho_psi)
    ok = ~bad_start
    out = {"runs": runs, "seed": seed, "noise": bool(noise is not None),
           "conditions": conditions.as_dict(), "latency_steps": d}
    out.update(summarize(judge, C[ok], rho[ok], sub[ok]))
    out.update({"infeasible_at_start": int(bad_start.sum()),
                "infeasible_runs": np.flatnonzero(bad_start).tolist(),
                "cost": C.tolist(), "robustness": rho.tolist()})
    if trajectories:
        out["x"] = x
    return out


def summarize(scenario, C: np.ndarray, rho: np.ndarray, sub: np.ndarray) -> dict:
    """The statistics of feasible runs: costs ``C``, robustness ``rho (runs,)``, ``sub (runs, M)``.

    With no run at all every statistic is None.
    """
    names = list(scenario.subtask_names)
    if rho.size == 0:
        return {k: None for k in ("cost_mean", "cost_std", "robustness_mean", "robustness_std",
                                  "satisfied_frac", "share_rho_min", "share_satisfied",
                                  "rho_quantiles", "worst_subtask")} | {
            "subtask_failures": dict.fromkeys(names, 0)}
    fails = np.sum(sub < scenario.rho_min, axis=0)
    share = float(np.mean(rho >= scenario.rho_min))
    q05, q50, q95 = np.quantile(rho, [0.05, 0.5, 0.95])
    return {"cost_mean": float(C.mean()), "cost_std": float(C.std()),
            "robustness_mean": float(rho.mean()), "robustness_std": float(rho.std()),
            "satisfied_frac": share, "share_rho_min": share,
            "share_satisfied": float(np.mean(rho >= 0.0)),
            "rho_quantiles": {"q05": float(q05), "q50": float(q50), "q95": float(q95)},
            "worst_subtask": names[int(np.argmax(fails))] if fails.max() > 0 else None,
            "subtask_failures": dict(zip(names, fails.tolist()))}

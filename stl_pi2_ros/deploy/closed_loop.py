"""The simulated deployment with online replanning, in one process (``stl-pi2 evaluate --replan``).

One run is a closed loop of the plant, the controllers and the replanner on simulated time,
step by step (``k = 0..T-1``):

1. **Replanning** (``ReplanLoop`` in lockstep, the ``replanner`` node's class, fed the
   plant's poses and the commands as the node is fed their messages). Once before the start,
   from the measured start, for a plan from step 0 (the robots wait for it), then at every
   ``k`` that is a multiple of the replan period, the replanner takes the trace observed so
   far, the states ``x_0..x_j`` with ``j = max(k - d, 0)`` (the latest pose, ``d`` steps old
   under a latency of ``d`` steps) and the commands ``u_0..u_{k-1}`` sent, and hands on a plan
   that takes effect at ``k + a`` (``Replanner``), stamped ``k dt``. The controllers'
   ``PlanBook`` holds it until the step boundary of ``k + a``; its latency is ``a dt``.
2. **Command.** ``u_k = sat(u_hat(x_{max(k - d, 0)}, k) + k_k)`` (``Model.commands``, the
   training rollout's row kernels), ``k_k`` the plan book's feedforward of step ``k``.
3. **Plant.** ``x_{k+1} = x_k + dt (f(x_k) + u_k + w_k)`` (``Model.integrate``), ``w_k`` the
   run's velocity noise.

Without noise, latency, offset and replanning this is the training rollout to the bit (the same
kernels, applied to the same numbers in the same order; the test checks it).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from .planbook import PlanBook
from .replan import Replanner
from .replan_loop import ReplanLoop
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
    loop = None if replanner is None else ReplanLoop(replanner, sync=True)

    def poses(k):                                     # the plant's poses of step k
        for i, r in enumerate(s.robots):
            loop.on_pose(r, x[k, 2 * i], x[k, 2 * i + 1], 0.0, k * step_ns, k * step_ns)

    if loop is not None:                              # the pre-start cycle, from x_0
        poses(0)
        for plan in loop.poll(0):
            book.offer(plan)
        loop.on_start(0)
    for k in range(s.T):
        if loop is not None:
            poses(k)
            if k > 0:
                for i, r in enumerate(s.robots):
                    loop.on_input(r, (k - 1) * step_ns, u[k - 1, 2 * i:2 * i + 2])
            for plan in loop.poll(k * step_ns):       # pending until their first step
                book.offer(plan)
        kff_k = book.feedforward(k, k * step_ns)
        seen = x[max(k - d, 0)]
        u[k] = model.commands(seen[None], k, kff_k[None], law.code, law.gain)[0]
        w = None if noise is None else noise[k][None]
        x[k + 1] = model.integrate(x[k][None], u[k][None], w)[0]
    return x, u, book


def _replanned_run(scenario, law, kff, settings, *, seed, run, learning, latency_steps, x0,
                   noise, replan):
    """Run ``run`` of ``evaluate_replan``: ``(x, u, replans, latencies_ms, improved, cycles)``."""
    rp = (Replanner(scenario, law, kff, settings, seed=seed, run=run, learning=learning,
                    latency_steps=latency_steps) if replan else None)
    x, u, book = closed_loop(scenario, law, kff, x0=x0, noise=noise,
                             latency_steps=latency_steps, replanner=rp)
    return (x, u, book.replans, list(book.latencies_ms),
            0 if rp is None else rp.improved, 0 if rp is None else rp.cycles)


def _replanned_run_one_thread(*args, **kwargs):
    """``_replanned_run`` in a worker process, its kernels and BLAS on one thread."""
    from ..training.runner import one_thread

    with one_thread():
        return _replanned_run(*args, **kwargs)


def evaluate_replan(scenario, theta: np.ndarray, *, base_law=None, runs: int = 30,
                    seed: int = 0, conditions=None, settings=None, replan: bool = True,
                    learning: str = "central", progress=None, jobs: int = 1) -> dict:
    """``runs`` simulated deployments under ``conditions``, with (or without) replanning.

    The draws are those of ``training.deployment.evaluate`` for the same seed (the noise from
    ``evaluation_rng(seed)``, the starts from ``evaluation_offset_rng(seed)``), so
    ``replan=False`` gives its figures (the closed loop is the fused rollout step by step) and
    the two are compared on the same runs. The result has every field of that ``evaluate``
    (``summarize``; infeasible starts left out alike) plus ``replan``: the settings, the mean
    count of plans applied per run (``replans``), the share of cycles that improved the plan
    and ``plan_latency_ms`` ``{median, max}`` over all runs.

    ``progress(i)`` is called after run ``i``. ``jobs > 1`` runs the runs in that many worker
    processes (joblib), each on one thread: every run has its own streams, so the result is
    the same to the bit (tested).
    """
    from dataclasses import asdict

    from ..core.streams import evaluation_offset_rng, evaluation_rng
    from ..training.deployment import (infeasible_at_start, nominal_conditions, starts,
                                       summarize)
    from .replan import ReplanSettings

    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise ConfigError(f"jobs = {jobs!r}: expected an integer >= 1")
    s = scenario
    if conditions is None:
        conditions = nominal_conditions(s)
    d = conditions.check(s.dt, s.R).latency_steps(s.dt)
    law = s.law(base_law)
    settings = settings or ReplanSettings()
    noise = conditions.noise(evaluation_rng(seed), runs, s.T, s.R)
    x0 = starts(s, conditions, evaluation_offset_rng(seed), runs)
    kff = np.cumsum(np.asarray(theta, dtype=float), axis=0)
    x = np.empty((runs, s.T + 1, s.n))
    u = np.empty((runs, s.T, s.m))
    replans, improved, cycles, latencies = [], 0, 0, []

    def arguments(i):
        return dict(seed=seed, run=i, learning=learning, latency_steps=d,
                    x0=None if x0 is None else x0[i],
                    noise=None if noise is None else noise[i], replan=replan)

    if jobs == 1:
        results = (_replanned_run(s, law, kff, settings, **arguments(i)) for i in range(runs))
    else:
        from joblib import Parallel, delayed

        results = Parallel(n_jobs=int(jobs), return_as="generator")(
            delayed(_replanned_run_one_thread)(s, law, kff, settings, **arguments(i))
            for i in range(runs))
    for i, (x[i], u[i], n_plans, lat_ms, n_improved, n_cycles) in enumerate(results):
        replans.append(n_plans)
        latencies += lat_ms
        improved += n_improved
        cycles += n_cycles
        if progress is not None:
            progress(i)
    rho_psi, sub, rho = s.task.evaluate(x)
    C = s.cost(x, u, rho_psi=rho_psi)
    bad = infeasible_at_start(s, rho_psi)
    ok = ~bad
    out = {"runs": runs, "seed": seed, "noise": bool(noise is not None),
           "conditions": conditions.as_dict(), "latency_steps": d}
    out.update(summarize(s, C[ok], rho[ok], sub[ok]))
    lat = np.asarray(latencies)
    out["replan"] = None if not replan else {
        **asdict(settings), "margin": settings.margin(s.rho_min), "learning": learning,
        "replans": float(np.mean(replans)),
        "improved_share": improved / cycles if cycles else 0.0,
        "plan_latency_ms": {"median": float(np.median(lat)) if lat.size else None,
                            "max": float(lat.max()) if lat.size else None}}
    out.update({"infeasible_at_start": int(bad.sum()),
                "infeasible_runs": np.flatnonzero(bad).tolist(),
                "cost": C.tolist(), "robustness": rho.tolist()})
    return out

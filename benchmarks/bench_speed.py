"""Speed of the hot path: training run, rollout throughput, robustness evaluation.

    python benchmarks/bench_speed.py [--repeat 3] [--deployment-only]

Prints figures (no pass/fail). The paper's settings on the three robots: K=50, N=100,
T=1000 steps, so one training run simulates 51 batches of 101 rollouts. The last section
(issue #16) times a training under deployment conditions against ``risk.draws`` ``D``: one
iteration simulates ``N D + D`` rollouts, so its time should grow at most linearly in ``D``;
and ``evaluate`` of 1000 runs under the deployment conditions.
"""

import argparse
import time
from pathlib import Path

import numba
import numpy as np

from stl_pi2_ros import load_scenario, train
from stl_pi2_ros.core.control_laws import LAW_PPC
from stl_pi2_ros.core.dynamics import drift_matrix

import opcount

ROOT = Path(__file__).resolve().parents[1]


def numpy_per_step_rollout(s, kff):
    """The plain alternative: vectorised over samples, one round of numpy calls per step."""
    B = kff.shape[0]
    F = drift_matrix(s.R, s.coupling, s.graph)
    x = np.empty((B, s.T + 1, s.n))
    u = np.empty((B, s.T, s.n))
    x[:, 0] = s.x0
    t_s = np.arange(s.T + 1) * s.dt
    gammas = [st.funnel.gamma(t_s) for st in s.subtasks]
    for t in range(s.T):
        uh = np.zeros((B, s.n))
        for st, g in zip(s.subtasks, gammas):
            rho, grad = st.formula.psi.smooth(x[:, t])
            xi = (st.funnel.rho_max - rho) / (st.funnel.rho_max - g[t])
            uh += st.weight * st.transform(xi)[:, None] * grad
        v = (uh + kff[:, t]).reshape(B, s.R, 2)
        nrm = np.linalg.norm(v, axis=-1, keepdims=True)
        v = np.where(nrm > 1.0, v / np.maximum(nrm, 1e-300), v)
        u[:, t] = v.reshape(B, s.n)
        x[:, t + 1] = x[:, t] + s.dt * (x[:, t] @ F.T + u[:, t])
    return x, u


def best(f, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def pi2_step(s, cov_structure, iterations=20):
    """Median time of one PI^2 step (ask + tell, no rollouts) at the scenario's N, T, m."""
    from stl_pi2_ros.training.runner import make_pi2, single_threaded_blas

    pi2 = make_pi2(s, s.pi2.with_overrides(cov_structure=cov_structure), seed=0)
    ts = []
    with single_threaded_blas():                 # as in a training run
        for _ in range(iterations + 2):          # the first two: compile or load the cache
            t0 = time.perf_counter()
            samples = pi2.ask()
            pi2.tell(samples, np.sum(samples ** 2, axis=(1, 2)))
            ts.append(time.perf_counter() - t0)
    return float(np.median(ts[2:]))


def normals_draw(s, iterations=20):
    """Median ms of one ask's standard normals ``(N, T, m)`` drawn by numpy, alone and with a
    second thread drawing as many from another generator at the same time (their ratio says
    what two threads give on this machine).
    """
    import threading

    shape = (s.pi2.samples, s.T, s.m)
    rngs = [np.random.default_rng(i) for i in range(2)]
    zs = [np.empty(shape) for _ in range(2)]
    alone, both = [], []
    for _ in range(iterations + 1):
        t0 = time.perf_counter()
        rngs[0].standard_normal(out=zs[0])
        alone.append(time.perf_counter() - t0)
        th = threading.Thread(target=rngs[1].standard_normal, kwargs={"out": zs[1]})
        t0 = time.perf_counter()
        th.start()
        rngs[0].standard_normal(out=zs[0])
        th.join()
        both.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(alone[1:])), 1e3 * float(np.median(both[1:]))


TARGETS = (  # issue #11, set on an earlier machine: (label, key, target, unit)
    ("full training", "train", 1.0, "s"),
    ("one batch", "batch", 6.0, "ms"),
    ("robustness per trace in a batch", "rob", 10.0, "µs"),
    ("robustness of one trace", "rob1", 20.0, "µs"),
    ("PI² step (full)", "pi2", 5.0, "ms"),
)


def training_phases(s, repeat):
    """Milliseconds per iteration of each phase of the fastest of ``repeat`` trainings, with
    the normals drawn ahead (``run(prefetch=True)``) and without (the default).
    """
    from stl_pi2_ros.training.runner import Trainer, run

    out = {}
    for ahead in (True, False):
        best_total, best_t = None, None
        for _ in range(repeat):
            tr = Trainer(s, seed=0)
            t = {}
            run(tr, timings=t, prefetch=ahead)
            total = sum(t.values())
            if best_total is None or total < best_total:
                best_total, best_t = total, t
        out[ahead] = {k: 1e3 * v / (tr.K + 1) for k, v in best_t.items()}
    return out


def median_time(f, repeat):
    """Median wall time of ``repeat`` calls of ``f`` (after one warm-up call)."""
    f()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def deployment_section(repeat: int, iterations: int = 3) -> None:
    """Training time per iteration against risk.draws D, and evaluate of 1000 runs (#16)."""
    from stl_pi2_ros import evaluate

    print("# training for the deployment (issue #16): time per iteration against risk.draws D")
    for name in ("navigation_deploy", "consensus_deploy"):
        s = load_scenario(ROOT / "config" / f"{name}.yaml")
        N = s.pi2.samples
        train(s, iterations=1, samples=2, risk_draws=2)                 # compile
        base = None
        for D in (1, 2, 4, 8):
            t = best(lambda: train(s, seed=0, iterations=iterations, risk_draws=D), repeat)
            per_it = t / (iterations + 1)
            base = per_it if base is None else base
            print(f"{name}, D = {D}: {N * D + D:5d} rollouts per iteration: {per_it:7.3f} s "
                  f"per iteration (x{per_it / base:.2f} of D = 1; x{per_it / base / D:.2f} of "
                  f"linear in D; best of {repeat})")
        theta = np.zeros((s.T, s.m))
        evaluate(s, theta, runs=10, conditions=s.deployment)
        t = best(lambda: evaluate(s, theta, runs=1000, conditions=s.deployment), repeat)
        print(f"{name}: evaluate --deployment --runs 1000: {t:7.2f} s (best of {repeat})")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--deployment-only", action="store_true",
                    help="only the section of issue #16 (training for the deployment)")
    args = ap.parse_args()
    if args.deployment_only:
        deployment_section(args.repeat)
        return
    s = load_scenario(ROOT / "config" / "consensus.yaml")
    t0 = time.perf_counter()
    train(s, iterations=1, samples=2)                     # JIT compile (or load the cache)
    t_compile = time.perf_counter() - t0

    t_train = best(lambda: train(s, seed=0), args.repeat)
    rng = np.random.default_rng(0)
    theta = rng.normal(scale=0.01, size=(101, s.T, s.m))
    kff = np.cumsum(theta, axis=1)
    # as in training: the kernel sums theta into the feedforward itself, into reused buffers
    out = (np.empty((101, s.T + 1, s.n)), np.empty((101, s.T, s.n)))
    t_roll = best(lambda: s.model.rollout(theta, None, LAW_PPC, cumulative=True, out=out),
                  max(args.repeat, 5))
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    t_roll1 = best(lambda: s.model.rollout(theta, None, LAW_PPC, cumulative=True, out=out),
                   max(args.repeat, 5))
    numba.set_num_threads(threads)
    x_roll = out[0]                  # the batch's states, for the expm1 share and the check
    x, u = s.model.rollout(kff[:100], None, LAW_PPC)
    t_rob = median_time(lambda: s.task.robustness(x), max(args.repeat, 5) * 20)
    x1 = x[0].copy()
    t_rob1 = median_time(lambda: s.task.robustness(x1), max(args.repeat, 5) * 200)
    t_rob_cost = best(lambda: s.cost(x, u), max(args.repeat, 5))
    t_np = best(lambda: numpy_per_step_rollout(s, kff), 1)
    xn, _ = numpy_per_step_rollout(s, kff)

    print("# three robots, paper settings (K=50, N=100, T=1000 steps, 7 subtasks)")
    print(f"first call (JIT compile or cache load):      {t_compile:8.2f} s")
    print(
        f"training run, K=50 x (N+1)=101 rollouts:     {t_train:8.2f} s   (best of {args.repeat})")
    print(f"one batch of 101 rollouts x 1000 steps:      {1e3 * t_roll:8.1f} ms")
    print(f"  the same on one thread:                    {1e3 * t_roll1:8.1f} ms")
    print(
        f"rollout throughput:                          {101 * s.T / t_roll / 1e6:8.2f} "
        f"M rollout-steps/s")
    ops = opcount.counts(s)
    taken = opcount.expm1_share(s, x_roll)
    cores = numba.get_num_threads()
    bound = opcount.bound_ns(ops, opcount.unit_costs())
    print(f"arithmetic per rollout step:                 {ops['flops']:.0f} flops, "
          f"{ops['div']:.0f} div, {ops['sqrt']:.0f} sqrt, {ops['expm1']:.0f} expm1 "
          f"(in every lane; {taken:.1f} needed)")
    print(f"  its bound on this machine:                 {bound:8.1f} ns per step on one core; "
          f"a batch >= {101 * s.T * bound / cores / 1e6:.2f} ms on {cores} cores; measured "
          f"{t_roll * 1e9 * cores / (101 * s.T * bound):.1f}x that")
    print(f"robustness, batch of 100 traces x 1001:      {1e3 * t_rob:8.2f} ms"
          f"  ({1e6 * t_rob / 100:.1f} µs/trace, median)")
    print(f"robustness, one trace alone:                 {1e6 * t_rob1:8.1f} µs"
          f"  (median)")
    print(f"robustness + cost of the same 100 traces:    {1e3 * t_rob_cost:8.2f} ms")
    print(f"plain per-step numpy rollout, one batch:     {t_np:8.2f} s  "
          f"(x{t_np / t_roll:.0f} slower; x51 batches = {51 * t_np:.0f} s per training run)")
    print(f"max |x_numpy - x_compiled| after 1000 steps: {np.abs(xn - x_roll).max():.1e} m")
    t_pi2 = {}
    for cs in ("full", "per_robot"):
        label = f"PI² step (ask + tell, no rollouts), {cs}:"
        t_pi2[cs] = pi2_step(s, cs)
        print(f"{label:45s}{1e3 * t_pi2[cs]:8.2f} ms per iteration (median of 20)")
    z_alone, z_both = normals_draw(s)
    print(f"  of it numpy's normals {s.pi2.samples}x{s.T}x{s.m}:          {z_alone:8.2f} ms "
          f"(two threads drawing twice as many: {z_both:.2f} ms, x{z_both / z_alone:.2f})")
    # in a training the next normals are drawn while the rollouts run: ask gets faster, the
    # rollout slower (they share the cores); tell includes scoring the batch
    for ahead, ph in training_phases(s, args.repeat).items():
        label = ("in a training, normals drawn ahead:" if ahead
                 else "in a training, normals drawn in ask:")
        print(f"{label:45s}ask {ph['ask']:5.2f} + rollout {ph['rollout']:5.2f} + tell "
              f"{ph['tell']:5.2f} = {ph['ask'] + ph['rollout'] + ph['tell']:5.2f} ms per "
              f"iteration (fastest of {args.repeat})")
    got = {"train": t_train, "batch": 1e3 * t_roll, "rob": 1e6 * t_rob / 100,
           "rob1": 1e6 * t_rob1, "pi2": 1e3 * t_pi2["full"]}
    print("# against the targets of issue #11 (set on an earlier, faster machine)")
    for label, key, target, unit in TARGETS:
        print(f"  {label + ':':34s}{got[key]:8.2f} {unit:2s} target <= {target:g} {unit}: "
              f"{'met' if got[key] <= target else 'not met'} (x{got[key] / target:.2f})")
    deployment_section(args.repeat)


if __name__ == "__main__":
    main()

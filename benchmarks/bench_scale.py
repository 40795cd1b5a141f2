"""Memory and time per PI^2 iteration against the robot count M (the ``squads`` family).

    python benchmarks/bench_scale.py [--robots 3 6 12 24 48] [--iterations 4] [--samples 100]
                                     [--set cov_structure=full ...] [--figure docs/img/scale.png]
    python benchmarks/bench_scale.py --base-law     # the PPC law alone against M (§22)

For each M: ``stl-pi2 scenario squads --robots M`` (in memory), one untimed iteration (the
kernels compile), then ``--iterations`` timed ones of the one-process runner
(``runner.run``, the shipped settings of the family: N = 100, ``cov_structure: per_robot``,
``weighting: per_robot``). Printed per M: subtasks, the median wall seconds per iteration and
its phases (``ask`` sampling, ``rollout``, ``tell`` scoring + update), the peak of numpy's
allocations during the timed iterations (``tracemalloc``: numpy reports its buffers to it) and
the memory estimate (``training.memory``); then each figure's ratio to the M = 3 one and the
log-log slope of time and memory against M (1 = linear). ``--figure`` writes the log-log plot.

The machine is shared (2 cores, up to 7 engineers): the medians are of a few iterations, and
the ratios, not the absolute seconds, are the figure of merit.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from stl_pi2_ros.scenario.families import generate
from stl_pi2_ros.scenario.loader import Scenario
from stl_pi2_ros.scenario.yaml12 import load
from stl_pi2_ros.training.memory import estimate
from stl_pi2_ros.training.runner import Trainer, run


def measure(M: int, iterations: int, samples: int, overrides: dict) -> dict:
    s = Scenario.from_dict(generate("squads", M))
    run(Trainer(s, iterations=1, samples=samples, **overrides))          # compile, warm up
    per_it, phases = [], []
    tracemalloc.start()
    for _ in range(iterations):
        # one training of one iteration = batch 1 (N + 1 rollouts, the update) + batch 2
        # (the mean alone); time the first batch only: that is an iteration
        tr = Trainer(s, iterations=1, samples=samples, **overrides)
        t = {}
        t0 = time.perf_counter()
        run(tr, timings=t)
        per_it.append(time.perf_counter() - t0)
        phases.append(t)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    med = float(np.median(per_it))
    ph = {k: float(np.median([p[k] for p in phases])) for k in ("ask", "rollout", "tell")}
    est = estimate(s.T, s.n, len(s.subtasks), samples, noise=s.has_noise).total
    return {"M": M, "subtasks": len(s.subtasks), "s_per_it": med, **ph, "peak_mib": peak / 2**20,
            "estimate_mib": est / 2**20}


def base_law_table(robots) -> None:
    """The base law alone (theta = 0) against M, for both ``base_law.mix`` (§22): the worst
    robustness, the share of violated subtasks, the energy per robot and the share of
    robot-steps whose command is at the input bound (saturated).
    """
    print(f"{'mix':>9} {'M':>3} {'rho':>7} {'violated':>9} {'C / robot':>9} {'saturated':>9}")
    for mix in ("uniform", "per_robot"):
        for M in robots:
            d = generate("squads", M)
            d["base_law"]["mix"] = mix
            s = Scenario.from_dict(d)
            x, u = s.rollout()
            sub = s.task.subtask_robustness(x)[0]
            speed = np.linalg.norm(u[0].reshape(s.T, s.R, 2), axis=-1)
            sat = float(np.mean(speed >= s.input_bound[None, :] * (1 - 1e-9)))
            print(f"{mix:>9} {M:3d} {sub.min():7.3f} {np.mean(sub < s.rho_min):9.0%} "
                  f"{float(s.cost(x, u)[0]) / M:9.3f} {sat:9.1%}", flush=True)


def slope(xs, ys) -> float:
    lx, ly = np.log(xs), np.log(ys)
    return float(np.polyfit(lx, ly, 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[3, 6, 12, 24, 48])
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--figure", default=None, help="write the log-log figure here (PNG)")
    ap.add_argument("--base-law", action="store_true",
                    help="print the base law alone against M instead (docs/decisions.md §22)")
    args = ap.parse_args()
    if args.base_law:
        base_law_table(args.robots)
        return
    overrides = {}
    for item in args.set:
        k, v = item.split("=", 1)
        overrides[k] = load(v, f"--set {item}")
    rows = []
    print(f"{'M':>3} {'subtasks':>8} {'s/iter':>8} {'ask':>7} {'rollout':>8} {'tell':>7} "
          f"{'peak MiB':>9} {'estimate':>9}", flush=True)
    for M in args.robots:
        r = measure(M, args.iterations, args.samples, overrides)
        rows.append(r)
        print(f"{M:3d} {r['subtasks']:8d} {r['s_per_it']:8.3f} {r['ask']:7.3f} "
              f"{r['rollout']:8.3f} {r['tell']:7.3f} {r['peak_mib']:9.1f} "
              f"{r['estimate_mib']:9.1f}", flush=True)
    base = rows[0]
    print(f"\nratios to M = {base['M']} (time, memory), targets from issue #18: "
          f"M=12 <= 4x, M=24 <= 8x, M=48 <= 16x")
    for r in rows:
        f = r["M"] / base["M"]
        print(f"  M = {r['M']:3d} ({f:4.0f}x the robots): time {r['s_per_it'] / base['s_per_it']:6.2f}x"
              f", memory {r['peak_mib'] / base['peak_mib']:6.2f}x")
    Ms = [r["M"] for r in rows]
    if len(rows) > 1:
        print(f"log-log slope: time {slope(Ms, [r['s_per_it'] for r in rows]):.2f}, memory "
              f"{slope(Ms, [r['peak_mib'] for r in rows]):.2f} (1 = linear)")
    if args.figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker

        fig, ax = plt.subplots(figsize=(5.5, 4))
        ax.loglog(Ms, [r["s_per_it"] for r in rows], "o-", label="time per iteration (s)")
        ax.loglog(Ms, [r["peak_mib"] / 1024 for r in rows], "s-", label="peak numpy memory (GiB)")
        lin = [base["s_per_it"] * M / base["M"] for M in Ms]
        ax.loglog(Ms, lin, "k:", label="linear in M (from M = 3)")
        ax.set_xlabel("robots M")
        ax.set_xticks(Ms, [str(M) for M in Ms])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_title(f"squads family, N = {args.samples}, one process")
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(args.figure, dpi=120)
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()

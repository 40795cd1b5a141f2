"""Speed of one replanning cycle (``deploy.replan.Replanner.replan``) on one core.

    python benchmarks/bench_replan.py [--repeat 5] [--run-dir RUN_DIR] [--steps 0,500]
    python benchmarks/bench_replan.py --prestart [--repeat 3] [--run-dir RUN_DIR] [--latency 5]

The issue's case: the three robots, the remaining horizon up to 1,000 steps (a cycle at step
``k = 0`` plans steps ``a..T-1``, ``a`` = 10 steps of the default ``replan_delay``), N = 50 rollouts,
3 iterations, each sample scored on the robustness of the full trace. numba and BLAS run on one
thread (``numba.set_num_threads(1)``, ``threadpoolctl``). Prints, per cycle, the wall time and
the CPU time of this process (the CPU time is the honest figure on a shared machine: it does
not count the time the process waits for a core), best and median of ``--repeat`` cycles, and
the phases (drawing the samples, rolling out, scoring, the PI^2 update). Figures, no pass/fail.
Without ``--run-dir`` the plan is the base law alone (theta = 0): the same work per cycle.
``--prestart``: the cycle before the start instead (``first_step=0``, the robots' wait for
their first plan), without and with its refinement (``replan_refine_iterations``), and the
predicted J of its plan.
"""

import argparse
import time
from pathlib import Path

import numba
import numpy as np
from threadpoolctl import threadpool_limits

from stl_pi2_ros import load_scenario
from stl_pi2_ros.deploy.replan import ReplanSettings, Replanner

ROOT = Path(__file__).resolve().parents[1]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--run-dir", default=None)
    p.add_argument("--steps", default="0,500", help="cycle steps k, comma-separated")
    p.add_argument("--latency", type=int, default=0, help="controllers' latency in steps")
    p.add_argument("--prestart", action="store_true",
                   help="time the pre-start cycle, without and with its refinement")
    args = p.parse_args()
    numba.set_num_threads(1)
    if args.run_dir:
        from stl_pi2_ros.deploy.run import load_run
        run = load_run(args.run_dir)
        s, law, kff = run.scenario, run.law, run.kff
    else:
        s = load_scenario(ROOT / "config" / "consensus.yaml")
        law, kff = s.base_law, np.zeros((s.T, s.m))
    settings = ReplanSettings()
    x, u = s.model.rollout(kff[None], None, law.code, law.gain)
    print(f"{s.name}: T = {s.T}, m = {s.m}, N = {settings.replan_samples}, "
          f"{settings.replan_iterations} iterations, latency {args.latency} steps, one thread")
    if args.prestart:
        with threadpool_limits(limits=1):
            prestart(s, law, kff, settings, args)
        return
    with threadpool_limits(limits=1):
        for k in (int(v) for v in args.steps.split(",")):
            rp = Replanner(s, law, kff, settings, latency_steps=args.latency)
            rp.replan(x[0, :k + 1], u[0, :k])           # compile / warm up
            walls, cpus = [], []
            rp.timings = dict.fromkeys(rp.timings, 0.0)
            for _ in range(args.repeat):
                w0, c0 = time.perf_counter(), time.process_time()
                plan = rp.replan(x[0, :k + 1], u[0, :k])
                walls.append(time.perf_counter() - w0)
                cpus.append(time.process_time() - c0)
            phases = ", ".join(f"{name} {1e3 * v / args.repeat:.1f}"
                               for name, v in rp.timings.items())
            print(f"k = {k:4d} (plans {plan.kff.shape[0]} steps): wall best "
                  f"{1e3 * min(walls):.1f} ms, median {1e3 * np.median(walls):.1f} ms; CPU best "
                  f"{1e3 * min(cpus):.1f} ms, median {1e3 * np.median(cpus):.1f} ms; phases (wall, "
                  f"ms per cycle): {phases}")


def prestart(s, law, kff, settings, args):
    """CPU time of the pre-start cycle without and with its refinement; its plan's J."""
    import dataclasses

    Replanner(s, law, kff, dataclasses.replace(settings, replan_initial_iterations=1,
                                               replan_refine_iterations=1),
              latency_steps=args.latency).replan(s.x0[None], np.zeros((0, s.m)),
                                                 first_step=0)            # compile
    for refine in (0, settings.replan_refine_iterations):
        st = dataclasses.replace(settings, replan_refine_iterations=refine)
        cpus, Js = [], []
        for r in range(args.repeat):
            rp = Replanner(s, law, kff, st, run=r, latency_steps=args.latency)
            c0 = time.process_time()
            plan = rp.replan(s.x0[None], np.zeros((0, s.m)), first_step=0)
            cpus.append(time.process_time() - c0)
            Js.append(plan.predicted["J"])
        print(f"pre-start, {st.replan_initial_iterations} + {refine} iterations: CPU best "
              f"{min(cpus):.2f} s, median {np.median(cpus):.2f} s; plan J median "
              f"{np.median(Js):.3f} (the learned plan {plan.predicted['J0']:.3f})")


if __name__ == "__main__":
    main()

"""Does block-diagonal exploration (``cov_structure: per_robot``) change the paper's results?

``learning: robots`` needs it: each robot adapts only its own ``(T, 2, 2)`` covariance blocks,
so the cross-robot entries of the full ``(T, m, m)`` covariance are dropped. This trains the
shipped three-robot scenario (and the simple navigation one, where both are the same: one
robot) on seeds 0..S-1 with both structures and prints the final cost and robustness::

    python benchmarks/bench_cov_structure.py [--seeds 10] [--scenario consensus.yaml]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from stl_pi2_ros import load_scenario, train

ROOT = Path(__file__).resolve().parents[1]


def fmt(vals, digits=4):
    v = np.asarray(vals)
    return (f"{v.mean():.{digits}f} ± {v.std():.{digits}f} "
            f"[{v.min():.{digits}f}, {v.max():.{digits}f}]")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--scenario", default="consensus.yaml")
    a = ap.parse_args()
    s = load_scenario(ROOT / "config" / a.scenario)
    t0 = time.perf_counter()
    print(f"scenario {s.name} (K = {s.pi2.iterations}, N = {s.pi2.samples}, "
          f"rho_min = {s.rho_min}), seeds 0-{a.seeds - 1}")
    print("| cov_structure | final C | final ρ | seeds with ρ ≥ ρ_min |")
    print("| --- | --- | --- | --- |")
    finals = {}
    for cs in ("full", "per_robot"):
        res = [train(s, seed=k, cov_structure=cs) for k in range(a.seeds)]
        C = [r.final["cost"] for r in res]
        rho = [r.final["robustness"] for r in res]
        finals[cs] = (np.array(C), np.array(rho))
        ok = sum(r >= s.rho_min for r in rho)
        print(f"| `{cs}` | {fmt(C, 3)} | {fmt(rho)} | {ok} of {a.seeds} |", flush=True)
    dC = finals["per_robot"][0] - finals["full"][0]
    drho = finals["per_robot"][1] - finals["full"][1]
    print(f"\nper seed, per_robot minus full: C {fmt(dC, 3)}, rho {fmt(drho)} "
          f"({time.perf_counter() - t0:.0f} s in all)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

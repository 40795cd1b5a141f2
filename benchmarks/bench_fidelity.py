"""Fidelity: the paper's reported numbers beside this implementation's.

    python benchmarks/bench_fidelity.py [--seeds 5] [--runs 30] [--noisy-only]

Prints a Markdown table (the README's fidelity table comes from this script). Every row
states its settings; "same budget" means the scenario's own K and N.
"""

import argparse
import time
from pathlib import Path

import numpy as np

from stl_pi2_ros import evaluate, load_scenario, train

ROOT = Path(__file__).resolve().parents[1]


def fmt(vals, digits=3):
    vals = np.asarray(vals, dtype=float)
    if vals.size == 1:
        return f"{vals[0]:.{digits}f}"
    return f"{vals.mean():.{digits}f} ± {vals.std():.{digits}f} [{vals.min():.{digits}f}, {vals.max():.{digits}f}]"


def runs(s, seeds, **kw):
    out = [train(s, seed=k, **kw) for k in seeds]
    return np.array([r.final["cost"] for r in out]), np.array([r.final["robustness"] for r in out]), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--noisy-only", action="store_true", help="only the noisy navigation rows")
    a = ap.parse_args()
    seeds = range(a.seeds)
    t0 = time.perf_counter()
    cons = load_scenario(ROOT / "config" / "consensus.yaml")
    nav = load_scenario(ROOT / "config" / "navigation.yaml")
    noisy = load_scenario(ROOT / "config" / "navigation_noisy.yaml")
    rows = []
    if a.noisy_only:
        noisy_rows(noisy, seeds, a, rows)
        print_rows(rows, t0)
        return

    x, u = cons.rollout()
    rows.append(("three robots, PPC, theta = 0 (base law alone)", "rho = -2.39, C = 4.87",
                 f"rho = {float(cons.task.robustness(x)[0]):.3f}, C = {float(cons.cost(x, u)[0]):.3f}"))
    notes = []
    for label, kw in [("as configured (Nesterov off)", {}),
                      ("Nesterov as Algorithm 1 writes it", dict(nesterov=True)),
                      ("Nesterov with adaptive restart", dict(nesterov=True, nesterov_restart=True)),
                      ("Nesterov off, covariance centred on the old mean", dict(cov_center="old")),
                      ("Nesterov off, sampling with C_t^(0) as Algorithm 1 writes",
                       dict(sample_cov="initial"))]:
        C, rho, res = runs(cons, seeds, **kw)
        rows.append((f"three robots, PPC, final, {label}, seeds 0-{a.seeds - 1}",
                     "rho = 0.020, C = 8.01", f"rho = {fmt(rho, 4)}; C = {fmt(C)}"))
        rms = np.mean([np.sqrt(np.mean(r.theta ** 2)) for r in res])
        ess = np.mean([h["ess"] for r in res for h in r.history[1:]])
        notes.append(f"{label}: rms(theta) = {rms:.4f}, mean ESS of the weights = {ess:.1f}")
    C, rho, _ = runs(cons, seeds, base_law="lin")
    rows.append((f"three robots, LIN, same budget (K=50, C_0 = 2e-4), seeds 0-{a.seeds - 1}",
                 "(not reported)", f"rho = {fmt(rho, 4)}; C = {fmt(C)}"))
    C, rho, _ = runs(cons, seeds, base_law="lin", iterations=200, cov_init=2e-3)
    rows.append((f"three robots, LIN, C_0 x10, K = 200, seeds 0-{a.seeds - 1}",
                 "rho = -0.041, C = 11.37", f"rho = {fmt(rho, 4)}; C = {fmt(C)}"))

    for law in ("ppc", "lin"):
        C, rho, _ = runs(nav, seeds, base_law=law)
        paper = "C = 4.50 s, rho = 0.046" if law == "ppc" else "(Fig. 3: slower convergence)"
        rows.append((f"simple navigation, {law.upper()}, no noise, seeds 0-{a.seeds - 1}", paper,
                     f"C = {fmt(C, 2)} s; rho = {fmt(rho, 4)}"))
    noisy_rows(noisy, seeds, a, rows)
    print_rows(rows, t0)
    print("\nthree robots, final theta of seeds 0-%d:" % (a.seeds - 1))
    for n in notes:
        print("  " + n)


def noisy_rows(noisy, seeds, a, rows):
    """Seed 0 as the paper reports one training; then the per-seed spreads over all seeds."""
    paper_noisy = {"lin": "C = 4.697 ± 0.229, rho = 0.104 ± 0.070",
                   "ppc": "C = 4.553 ± 0.256, rho = 0.054 ± 0.018"}
    for law in ("lin", "ppc"):
        evs = []
        for k in seeds:
            r = train(noisy, base_law=law, seed=k)
            evs.append(evaluate(noisy, r.theta, base_law=law, runs=a.runs, seed=0))
        ev = evs[0]
        rows.append((f"simple navigation, noise, {law.upper()}, seed 0, {a.runs} noisy runs",
                     paper_noisy[law],
                     f"C = {ev['cost_mean']:.3f} ± {ev['cost_std']:.3f}, "
                     f"rho = {ev['robustness_mean']:.3f} ± {ev['robustness_std']:.3f}"))
        rows.append((f"simple navigation, noise, {law.upper()}, seeds 0-{len(evs) - 1}, "
                     f"{a.runs} noisy runs each: mean C, mean rho, and rho's spread per seed",
                     paper_noisy[law],
                     f"C = {fmt([e['cost_mean'] for e in evs])}; "
                     f"rho = {fmt([e['robustness_mean'] for e in evs])}; "
                     f"spread of rho {fmt([e['robustness_std'] for e in evs])}"))


def print_rows(rows, t0):
    print("| case | paper | this implementation |")
    print("| --- | --- | --- |")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")
    print(f"\n(mean ± std [min, max] over seeds; {time.perf_counter() - t0:.0f} s in all)")


if __name__ == "__main__":
    main()

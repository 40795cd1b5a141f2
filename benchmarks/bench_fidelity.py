"""Fidelity: the paper's reported numbers beside this implementation's.

    python benchmarks/bench_fidelity.py [--seeds 5] [--jobs J] [--dir DIR]

Prints a Markdown table (the fidelity table of docs/results.md comes from this script). Every row
states its settings; "same budget" means the scenario's own K and N. A thin call of
``stl-pi2 experiment compare`` (three robots, simple navigation) and ``noise`` (seed 0, 30
noisy runs), so the runs are kept in ``DIR`` (default ``experiments/fidelity``) and a second
call only reprints.
"""

import argparse
import time
from pathlib import Path

import numpy as np

from stl_pi2_ros import load_scenario
from stl_pi2_ros.experiments import run_experiment
from stl_pi2_ros.experiments.catalog import PAPER
from stl_pi2_ros.experiments.spec import Variant

ROOT = Path(__file__).resolve().parents[1]

CONSENSUS = [  # (variant, row label, overrides)
    ("shipped", "as configured (Nesterov off)", {}),
    ("nesterov", "Nesterov as Algorithm 1 writes it", {"nesterov": True}),
    ("restart", "Nesterov with adaptive restart", {"nesterov": True, "nesterov_restart": True}),
    ("old-centre", "Nesterov off, covariance centred on the old mean", {"cov_center": "old"}),
    ("initial-cov", "Nesterov off, sampling with C_t^(0) as Algorithm 1 writes",
     {"sample_cov": "initial"}),
]


def fmt(vals, digits=3):
    vals = np.asarray(vals, dtype=float)
    if vals.size == 1:
        return f"{vals[0]:.{digits}f}"
    return (f"{vals.mean():.{digits}f} ± {vals.std():.{digits}f} "
            f"[{vals.min():.{digits}f}, {vals.max():.{digits}f}]")


def finals(records):
    return (np.array([r["final"]["cost"] for r in records]),
            np.array([r["final"]["robustness"] for r in records]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=None, help="parallel runs (default: every core)")
    ap.add_argument("--dir", default=str(ROOT / "experiments" / "fidelity"))
    a = ap.parse_args()
    seeds, n = list(range(a.seeds)), a.seeds
    t0 = time.perf_counter()
    cfg = ROOT / "config"
    cons = load_scenario(cfg / "consensus.yaml")
    variants = [Variant(v, {"base_law": "ppc", **ov}) for v, _, ov in CONSENSUS]
    variants += [Variant("lin", {"base_law": "lin"}),
                 Variant("lin-x10-K200", {"base_law": "lin", "iterations": 200,
                                          "cov_init": 10 * cons.pi2.cov_init})]
    c = run_experiment("compare", scenarios=[cfg / "consensus.yaml"], variants=variants,
                       seeds=seeds, jobs=a.jobs, out=Path(a.dir) / "consensus", quiet=False)
    nav = run_experiment("compare", scenarios=[cfg / "navigation.yaml"],
                         variants=[Variant("ppc", {"base_law": "ppc"}),
                                   Variant("lin", {"base_law": "lin"})],
                         seeds=seeds, jobs=a.jobs, out=Path(a.dir) / "navigation", quiet=False)
    noisy = run_experiment("noise", seeds=[0], jobs=a.jobs, out=Path(a.dir) / "noise",
                           quiet=False)

    paper = PAPER["three-robots"]
    x, u = cons.rollout()
    rows = [("three robots, PPC, theta = 0 (base law alone)",
             f"rho = {paper['initial']['rho']}, C = {paper['initial']['cost']}",
             f"rho = {float(cons.task.robustness(x)[0]):.3f}, "
             f"C = {float(cons.cost(x, u)[0]):.3f}")]
    notes = []
    for v, label, _ in CONSENSUS:
        recs = c["records"]["consensus", v]
        C, rho = finals(recs)
        rows.append((f"three robots, PPC, final, {label}, seeds 0-{n - 1}",
                     f"rho = {paper['ppc']['rho']:.3f}, C = {paper['ppc']['cost']}",
                     f"rho = {fmt(rho, 4)}; C = {fmt(C)}"))
        rms = np.mean([np.sqrt(np.mean(np.square(r["theta"]))) for r in recs])
        ess = np.mean([h["ess"] for r in recs for h in r["history"][1:]])
        notes.append(f"{label}: rms(theta) = {rms:.4f}, mean ESS of the weights = {ess:.1f}")
    C, rho = finals(c["records"]["consensus", "lin"])
    rows.append((f"three robots, LIN, same budget (K=50, C_0 = 2e-4), seeds 0-{n - 1}",
                 "(not reported)", f"rho = {fmt(rho, 4)}; C = {fmt(C)}"))
    C, rho = finals(c["records"]["consensus", "lin-x10-K200"])
    rows.append((f"three robots, LIN, C_0 x10, K = 200, seeds 0-{n - 1}",
                 f"rho = {paper['lin']['rho']}, C = {paper['lin']['cost']}",
                 f"rho = {fmt(rho, 4)}; C = {fmt(C)}"))
    for law in ("ppc", "lin"):
        C, rho = finals(nav["records"]["navigation", law])
        ref = PAPER["navigation"]
        text = (f"C = {ref['cost']:.2f} s, rho = {ref['rho']}" if law == "ppc"
                else "(Fig. 3: slower convergence)")
        rows.append((f"simple navigation, {law.upper()}, no noise, seeds 0-{n - 1}", text,
                     f"C = {fmt(C, 2)} s; rho = {fmt(rho, 4)}"))
    for law in ("lin", "ppc"):
        ev = noisy["records"]["navigation_noisy", law][0]["evaluation"]
        ref = PAPER["noise"][law]
        rows.append((f"simple navigation, noise, {law.upper()}, seed 0, {ev['runs']} noisy runs",
                     f"C = {ref['cost_mean']:.3f} ± {ref['cost_std']:.3f}, "
                     f"rho = {ref['rho_mean']:.3f} ± {ref['rho_std']:.3f}",
                     f"C = {ev['cost_mean']:.3f} ± {ev['cost_std']:.3f}, "
                     f"rho = {ev['robustness_mean']:.3f} ± {ev['robustness_std']:.3f}"))

    print("| case | paper | this implementation |")
    print("| --- | --- | --- |")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")
    print(f"\n(mean ± std [min, max] over seeds; {time.perf_counter() - t0:.0f} s in all)")
    print("\nthree robots, final theta of seeds 0-%d:" % (n - 1))
    for line in notes:
        print("  " + line)


if __name__ == "__main__":
    main()

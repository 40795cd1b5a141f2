"""Convergence of PPC- and LIN-guided PI^2 on the simple navigation task (the paper's Fig. 3).

    python benchmarks/bench_convergence.py [--seeds 20] [--out docs/img/convergence_comparison.png]

For each setting (Nesterov on/off, sample size N, minimum covariance C_min) it trains both
variants from ``--seeds`` seeds and prints, per variant, the mean final cost and robustness,
the share of seeds whose final policy meets rho_min, and the first iteration after which the
mean cost over the seeds stays at or below 4.5 s (the paper's result); it draws the mean cost and robustness against
iteration into one PNG.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from stl_pi2_ros import load_scenario, train

ROOT = Path(__file__).resolve().parents[1]

SETTINGS = [
    ("Nesterov", [("on", dict(nesterov=True)), ("off", dict(nesterov=False))]),
    ("sample size N", [("N = 20", dict(samples=20)), ("N = 50", dict(samples=50)),
                       ("N = 100", dict(samples=100))]),
    ("minimum covariance", [("C_min = 2e-5", dict(cov_min=2e-5)),
                            ("C_min = 2e-4", dict(cov_min=2e-4)),
                            ("C_min = 2e-3", dict(cov_min=2e-3))]),
]


def curves(s, law, seeds, kw):
    runs = [train(s, base_law=law, seed=k, **kw).history for k in seeds]
    C = np.array([[h["cost"] for h in hist] for hist in runs])
    rho = np.array([[h["robustness"] for h in hist] for hist in runs])
    return C, rho


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "convergence_comparison.png"))
    a = ap.parse_args()
    s = load_scenario(ROOT / "config" / "navigation.yaml")
    seeds = range(a.seeds)
    t0 = time.perf_counter()
    fig = Figure(figsize=(13, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(SETTINGS), sharex=True)
    print(f"simple navigation, {a.seeds} seeds per line, K = {s.pi2.iterations}, "
          f"rho_min = {s.rho_min}; the scenario's other settings")
    print("| setting | base law | final C (s) | final rho | seeds meeting rho_min | "
          "iterations until mean C <= 4.5 s |")
    print("| --- | --- | --- | --- | --- | --- |")
    for col, (title, variants) in enumerate(SETTINGS):
        for vi, (label, kw) in enumerate(variants):
            for law, color in (("ppc", "tab:red"), ("lin", "tab:blue")):
                C, rho = curves(s, law, seeds, kw)
                it = np.arange(C.shape[1])
                style = ["-", "--", ":"][vi]
                axes[0, col].plot(it, C.mean(0), style, color=color, label=f"{law.upper()}, {label}")
                axes[1, col].plot(it, rho.mean(0), style, color=color)
                above = np.flatnonzero(C.mean(0) > 4.5)
                first = int(above[-1]) + 1 if above.size else 0
                first = first if first < C.shape[1] else None
                print(f"| {title}: {label} | {law.upper()} | {C[:, -1].mean():.3f} ± {C[:, -1].std():.3f} "
                      f"| {rho[:, -1].mean():.4f} ± {rho[:, -1].std():.4f} "
                      f"| {np.mean(rho[:, -1] >= s.rho_min):.0%} | {first if first is not None else 'never'} |",
                      flush=True)
        axes[0, col].set_title(title)
        axes[0, col].legend(fontsize=7)
        axes[1, col].axhline(s.rho_min, color="k", lw=0.8, ls="-.")
        axes[1, col].set_xlabel("iteration")
        axes[1, col].set_ylim(-0.3, 0.12)
    axes[0, 0].set_ylabel("cost C [s] (mean over seeds)")
    axes[1, 0].set_ylabel("robustness rho (mean over seeds)")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"\nwrote {a.out} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()

"""Convergence of PPC- and LIN-guided PI^2 on the simple navigation task (the paper's Fig. 3).

    python benchmarks/bench_convergence.py [--seeds 20] [--jobs J] [--dir DIR]
                                           [--out docs/img/convergence_comparison.png]

A thin call of ``stl-pi2 experiment convergence`` (``stl_pi2_ros.experiments``): for each
setting (Nesterov on/off, sample size N, minimum covariance C_min) it trains both variants
from ``--seeds`` seeds and prints, per variant, the mean final cost and robustness, the share
of seeds whose final policy meets rho_min, and the first iteration after which the mean cost
over the seeds stays at or below 4.5 s (the paper's result); it draws the mean cost and
robustness against iteration, with a ± std band, into one PNG. The runs are kept in
``DIR/runs`` (default ``experiments/convergence``), so a second call only redraws.
"""

import argparse
import shutil
from pathlib import Path

from stl_pi2_ros.experiments import run_experiment

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=None, help="parallel runs (default: every core)")
    ap.add_argument("--dir", default=str(ROOT / "experiments" / "convergence"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "convergence_comparison.png"))
    a = ap.parse_args()
    res = run_experiment("convergence", seeds=range(a.seeds), jobs=a.jobs, out=a.dir,
                         quiet=False)
    print(f"simple navigation, {a.seeds} seeds per line; the scenario's other settings")
    print(res["markdown"])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(Path(a.dir) / "figures" / "convergence.png", a.out)
    print(f"\nwrote {a.out} ({res['wall_s']:.0f} s; {len(res['computed'])} runs computed, "
          f"{len(res['reused'])} reused)")


if __name__ == "__main__":
    main()

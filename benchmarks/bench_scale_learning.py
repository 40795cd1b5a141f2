"""Learning against the robot count M: first iteration with rho >= rho_min, per seed.

    python benchmarks/bench_scale_learning.py --robots 12 --seeds 0-4 --iterations 50 \
        [--family ring] [--set weighting=trajectory ...] [--set base_law.mix=uniform] \
        --out docs/results/scale_M12.jsonl
    python benchmarks/bench_scale_learning.py --plot docs/results/scale_*.jsonl \
        --figure docs/img/scale_learning.png

Each run is ``stl-pi2 scenario FAMILY --robots M`` (``squads`` unless ``--family`` says
otherwise) trained in one process (``train``) with the family's settings (``--set`` overrides
a training setting, e.g. the paper's global weighting, or with ``base_law.`` the scenario's
base law, e.g. the paper's ``base_law.mix=uniform``); one JSON line per
seed: the settings, the first iteration whose mean policy has ``rho >= rho_min`` (None if
none), the final cost and robustness, every iteration's robustness and the wall seconds per
iteration. ``--plot`` prints the table of docs/scaling.md from such files and draws the mean
robustness against the iteration per M and setting.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from stl_pi2_ros.scenario.families import generate
from stl_pi2_ros.scenario.loader import Scenario
from stl_pi2_ros.scenario.yaml12 import load
from stl_pi2_ros.training.runner import train


def seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in text.split(",")]


def learn(M: int, seed: int, K: int, overrides: dict, family: str = "squads") -> dict:
    d = generate(family, M)
    pi2 = {}
    for k, v in overrides.items():
        if k.startswith("base_law."):
            d["base_law"][k.split(".", 1)[1]] = v
        else:
            pi2[k] = v
    s = Scenario.from_dict(d)
    t0 = time.perf_counter()
    r = train(s, seed=seed, iterations=K, **pi2)
    wall = time.perf_counter() - t0
    rho = [h["robustness"] for h in r.history]
    first = next((h["iteration"] for h in r.history if h["robustness"] >= s.rho_min), None)
    return {"family": family, "M": M, "seed": seed, "K": K, "set": overrides,
            "first_ok": first,
            "rho": r.final["robustness"], "C": r.final["cost"], "rho_min": s.rho_min,
            "rho_history": rho, "s_per_iteration": wall / (K + 1)}


def label(row) -> str:
    """Name the row by its family (when not squads) and settings."""
    lab = ", ".join(f"{k}={v}" for k, v in sorted(row["set"].items())) or "family settings"
    family = row.get("family", "squads")
    return lab if family == "squads" else f"{family}: {lab}"


def plot(files, figure) -> None:
    rows = [json.loads(line) for f in files for line in Path(f).read_text().splitlines()
            if line.strip()]
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["M"], label(r), r["K"]), []).append(r)
    print(f"| M | setting | K | seeds | rho >= rho_min by iteration (per seed) | reached | "
          f"final rho | final C | s / iteration |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for (M, lab, K), rs in sorted(groups.items()):
        firsts = [r["first_ok"] for r in rs]
        got = sum(f is not None for f in firsts)
        rho = np.array([r["rho"] for r in rs])
        C = np.array([r["C"] for r in rs])
        sp = np.array([r["s_per_iteration"] for r in rs])
        print(f"| {M} | {lab} | {K} | {','.join(str(r['seed']) for r in rs)} | "
              f"{', '.join('—' if f is None else str(f) for f in firsts)} | {got}/{len(rs)} | "
              f"{rho.mean():.4f} ± {rho.std():.4f} | {C.mean():.2f} ± {C.std():.2f} | "
              f"{np.median(sp):.2f} |")
    if figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 4))
        for (M, lab, K), rs in sorted(groups.items()):
            h = np.array([r["rho_history"] for r in rs])
            ls = "-" if lab.endswith("family settings") else "--"
            ax.plot(np.arange(h.shape[1]), h.mean(axis=0), ls, label=f"M = {M} ({lab})")
        ax.axhline(rs[0]["rho_min"], color="k", lw=0.8, ls=":", label="rho_min")
        ax.set_ylim(-0.3, 0.06)
        ax.set_xlabel("iteration")
        ax.set_ylabel("robustness of the mean policy (mean over seeds)")
        families = sorted({r.get("family", "squads") for r in rows})
        ax.set_title(f"{' and '.join(families)} famil{'y' if len(families) == 1 else 'ies'}, "
                     f"N = 100, one process")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(figure, dpi=120)
        print(f"wrote {figure}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int)
    ap.add_argument("--family", default="squads", help="scenario family (default squads)")
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", help="JSON lines file to append to")
    ap.add_argument("--plot", nargs="+", metavar="FILE.jsonl")
    ap.add_argument("--figure")
    args = ap.parse_args()
    if args.plot:
        plot(args.plot, args.figure)
        return
    overrides = {}
    for item in args.set:
        k, v = item.split("=", 1)
        overrides[k] = load(v, f"--set {item}")
    for seed in seeds(args.seeds):
        row = learn(args.robots, seed, args.iterations, overrides, args.family)
        line = json.dumps(row)
        print({k: row[k] for k in ("M", "seed", "first_ok", "rho", "C", "s_per_iteration")},
              flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")


if __name__ == "__main__":
    main()

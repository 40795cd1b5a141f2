"""The ideas beyond the paper against the plain method: seeds x scenarios x variants.

    python benchmarks/bench_extensions.py [--seeds 0-9] [--jobs 2] [--out runs/bench_extensions]
        [--scenarios consensus navigation navigation_noisy] [--variants plain per_step ...]
        [--variant NAME:KEY=VALUE,KEY=VALUE ...]

Every run keeps its scenario's rollout budget (K x N); a variant only changes settings that are
``--set``-style PI^2 overrides, so ``stl-pi2 experiment compare`` can replace this script. Each
run's result is a JSON file under ``OUT/runs/`` (written atomically; a rerun skips what exists),
the table is printed and written to ``OUT/table.md``. Runs go to ``--jobs`` processes with the
compiled kernels and BLAS held to one thread each.

Columns: median [min, max] over the seeds of the final mean policy's cost C and robustness rho,
the share of seeds with rho >= rho_min, and "rollouts to C_plain": the median over seeds of the
rollouts (iterations x N) after which the mean policy first reaches the plain method's median
final cost while meeting rho_min ("-" if fewer than half of the seeds do).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"                  # before numpy / numba load, inherited by the workers

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

#: the variants of the CHANGELOG's table (each a set of --set overrides); the defaults of a setting
#: are left out, so "ess" is ess_target 0.2 and "dual" is lam_step 0.5, lam_margin 0
VARIANTS = {
    "plain": {},
    "per_step": {"weighting": "per_step"},
    "ess": {"temperature": "ess"},
    "ess30": {"temperature": "ess", "ess_target": 0.3},
    "ess40": {"temperature": "ess", "ess_target": 0.4},
    "funnel": {"funnel_adapt": "shift"},
    "ess_funnel": {"temperature": "ess", "funnel_adapt": "shift", "funnel_step": 0.02,
                   "funnel_max": 0.3},
    "dual": {"lam_schedule": "dual"},
    "dual_m": {"lam_schedule": "dual", "lam_margin": 0.005},
    "dual_s02": {"lam_schedule": "dual", "lam_margin": 0.005, "lam_step": 0.2},
    "ess_dual_m": {"temperature": "ess", "lam_schedule": "dual", "lam_margin": 0.005},
    "ess_dual_s02": {"temperature": "ess", "lam_schedule": "dual", "lam_margin": 0.005,
                     "lam_step": 0.2},
    "ess_dual_m2": {"temperature": "ess", "lam_schedule": "dual", "lam_margin": 0.002},
}


def parse_seeds(s: str) -> list[int]:
    if "-" in s:
        a, b = (int(v) for v in s.split("-"))
        if b < a:
            raise SystemExit(f"--seeds {s}: the range runs backwards")
        return list(range(a, b + 1))
    return [int(v) for v in s.split(",")]


def parse_variant(spec: str) -> tuple[str, dict]:
    from stl_pi2_ros.scenario import yaml12

    name, _, body = spec.partition(":")
    out = {}
    for item in filter(None, body.split(",")):
        k, _, v = item.partition("=")
        out[k.strip()] = yaml12.load_value(v, f"--variant {spec}: {k.strip()}")
    return name, out


def run_one(scenario: str, variant: str, overrides: dict, seed: int, path: str) -> dict:
    from stl_pi2_ros import load_scenario, train

    s = load_scenario(ROOT / "config" / f"{scenario}.yaml")
    t0 = time.perf_counter()
    r = train(s, seed=seed, **overrides)
    res = {"scenario": scenario, "variant": variant, "overrides": overrides, "seed": seed,
           "rho_min": s.rho_min, "K": r.pi2_config.iterations, "N": r.pi2_config.samples,
           "cost": r.final["cost"], "robustness": r.final["robustness"],
           "history_cost": [h["cost"] for h in r.history],
           "history_rho": [h["robustness"] for h in r.history],
           "wall_s": time.perf_counter() - t0}
    tmp = Path(path).with_suffix(".tmp")
    tmp.write_text(json.dumps(res))
    tmp.replace(path)
    return res


def rollouts_to(res: dict, target: float) -> float:
    """Rollouts after which the mean first has C <= target and rho >= rho_min (inf if never)."""
    for k, (c, r) in enumerate(zip(res["history_cost"], res["history_rho"])):
        if c <= target and r >= res["rho_min"]:
            return k * res["N"]
    return float("inf")


def table(results: list[dict], scenarios, variants) -> str:
    lines = ["| scenario | variant | K x N | C median [min, max] | rho median [min, max] | "
             "rho >= rho_min | rollouts to C_plain |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for sc in scenarios:
        plain = [r for r in results if r["scenario"] == sc and r["variant"] == "plain"]
        target = float(np.median([r["cost"] for r in plain])) if plain else None
        for v in variants:
            rs = [r for r in results if r["scenario"] == sc and r["variant"] == v]
            if not rs:
                continue
            C = np.array([r["cost"] for r in rs])
            rho = np.array([r["robustness"] for r in rs])
            ok = np.mean(rho >= rs[0]["rho_min"])
            if target is None:
                reach = "-"
            else:
                n = np.array([rollouts_to(r, target) for r in rs])
                med = np.median(n)
                reach = "-" if not np.isfinite(med) else f"{med:.0f}"
            lines.append(f"| {sc} | {v} | {rs[0]['K']} x {rs[0]['N']} | {np.median(C):.3f} "
                         f"[{C.min():.3f}, {C.max():.3f}] | {np.median(rho):.4f} "
                         f"[{rho.min():.4f}, {rho.max():.4f}] | {100 * ok:.0f} % "
                         f"({len(rs)} seeds) | {reach} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default="runs/bench_extensions")
    p.add_argument("--scenarios", nargs="+",
                   default=["consensus", "navigation", "navigation_noisy"])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS))
    p.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="an extra variant, e.g. 'ess40:temperature=ess,ess_target=0.4'")
    args = p.parse_args(argv)
    if args.jobs < 1:
        raise SystemExit(f"--jobs {args.jobs}: expected at least 1")
    variants = {v: VARIANTS[v] for v in args.variants}
    for spec in args.variant:
        name, ov = parse_variant(spec)
        variants[name] = ov
    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)

    results, todo = [], []
    for sc in args.scenarios:
        for v, ov in variants.items():
            for seed in seeds:
                path = out / "runs" / f"{sc}__{v}__s{seed}.json"
                if path.is_file():
                    results.append(json.loads(path.read_text()))
                else:
                    todo.append((sc, v, ov, seed, str(path)))
    t0 = time.perf_counter()
    print(f"{len(results)} runs done before, {len(todo)} to run on {args.jobs} processes",
          file=sys.stderr)
    if todo:
        import multiprocessing as mp

        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(run_one, *t) for t in todo]
            for i, f in enumerate(as_completed(futures), 1):
                r = f.result()
                results.append(r)
                print(f"[{i}/{len(todo)}] {r['scenario']} {r['variant']} seed {r['seed']}: "
                      f"C = {r['cost']:.4f}, rho = {r['robustness']:.4f} "
                      f"({r['wall_s']:.1f} s)", file=sys.stderr)
    text = table(results, args.scenarios, list(variants))
    (out / "table.md").write_text(text + "\n")
    print(text)
    print(f"wall time {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``stl-pi2 experiment``: the paper's experiments, and any comparison, as one command each.

::

    stl-pi2 experiment NAME [SCENARIO ...] [--seeds 0-9] [--jobs J] [--out DIR] [--quick]
                            [--variant NAME:KEY=VALUE,...]... [--variants FILE]
                            [--set KEY=VALUE]... [--cost-target C] [--quiet]

``NAME`` is ``convergence``, ``noise``, ``three-robots`` or ``compare`` (``catalog``);
``SCENARIO`` files and ``--variant(s)`` are for ``compare`` (``spec``). The runs go through
``sweep.run_sweep`` (parallel, resumable); the tables and figures come from the records.

Output (``DIR``, default ``experiments/NAME``)::

    DIR/runs/<key>.json          one record per (scenario, variant, seed)
    DIR/tables/*.csv, *.json     the same rows in both
    DIR/figures/*.png
    DIR/experiment.json          command, seeds, jobs, machine, wall time, runs computed/reused

From Python: ``run_experiment("convergence", seeds=[0, 1], quick=True, out="tmp")``; inside
``joblib.parallel_config(backend="dask")`` the runs go to a Dask cluster.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

from ..errors import ConfigError
from .catalog import EXPERIMENTS, Options
from .spec import (Variant, load_variants_file, parse_assignments, parse_jobs, parse_seeds,
                   parse_variant, unique_variants)
from .sweep import run_sweep, spec_dict

__all__ = ["EXPERIMENTS", "run_experiment", "add_parser"]


def run_experiment(name: str, *, seeds=None, jobs: int | None = None, out=None,
                   quick: bool = False, scenarios=(), variants: list[Variant] | None = None,
                   common: dict | None = None, cost_target: float | None = None,
                   quiet: bool = True, argv=None) -> dict:
    """Plan, sweep and report one experiment; return what was written and the run counts.

    Parameters
    ----------
    name : str
        A key of ``EXPERIMENTS``.
    seeds : list of int, optional
        Default: the experiment's (20 for ``convergence``, 0-9 otherwise).
    jobs : int, optional
        Parallel runs; None: every core (or every worker of the active joblib backend).
    out : path, optional
        Default ``experiments/NAME``.
    quick : bool
        Tiny K and N, a few evaluation runs: a smoke test, not a result.
    scenarios, variants, common, cost_target
        ``compare``'s scenario files and variants; ``--set`` overrides for every run; the
        cost whose first crossing by the mean curve is counted.

    Returns
    -------
    dict
        ``tables``, ``figures`` (paths), ``markdown``, ``computed`` and ``reused`` (run keys),
        ``wall_s``, ``out``, and ``records``: the run records of each (scenario name, variant
        name), in seed order.
    """
    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r}; known: {sorted(EXPERIMENTS)}")
    exp = EXPERIMENTS[name]
    if (scenarios or variants) and not exp.takes_scenarios:
        raise ConfigError(f"experiment {name}: scenario files and --variant(s) are for "
                          f"'compare'; {name} has its own")
    seeds = parse_seeds(exp.default_seeds) if seeds is None else list(seeds)
    if not seeds:
        raise ConfigError("--seeds: no seeds given")
    opts = Options(seeds=seeds, quick=quick, common=dict(common or {}),
                   scenarios=[str(s) for s in scenarios], variants=list(variants or []),
                   cost_target=cost_target)
    out = Path(out or Path("experiments") / name)
    t0 = time.perf_counter()
    load0 = _load()
    lines = exp.plan(opts)
    specs = [s for ln in lines for s in ln.specs]
    sweep = run_sweep(specs, out / "runs", jobs, quiet=quiet)
    sweep_s = time.perf_counter() - t0
    rep = exp.report(lines, sweep["records"], out, opts)
    wall = time.perf_counter() - t0
    meta = {"experiment": name, "arguments": argv, "seeds": seeds, "jobs": jobs, "quick": quick,
            "common": opts.common, "runs": len({s.key for s in specs}),
            "computed": sweep["computed"], "reused": sweep["reused"],
            "sweep_s": sweep_s, "wall_s": wall,
            "machine": {"platform": platform.platform(), "python": platform.python_version(),
                        "cpus": os.cpu_count(), "load_before": load0, "load_after": _load()},
            "specs": [spec_dict(s) for s in specs]}
    (out / "experiment.json").write_text(json.dumps(meta, indent=1))
    return {**rep, "computed": sweep["computed"], "reused": sweep["reused"], "wall_s": wall,
            "out": out, "records": {(ln.scenario, ln.variant.name): ln.records(sweep["records"])
                                    for ln in lines}}


def _load():
    try:
        return list(os.getloadavg())
    except OSError:                                   # pragma: no cover (not on Linux)
        return None


# ----- command line ---------------------------------------------------------------------------
def add_parser(subparsers) -> None:
    """Register ``experiment`` on the ``stl-pi2`` subparsers (cli.build_parser)."""
    names = ", ".join(EXPERIMENTS)
    e = subparsers.add_parser(
        "experiment", help="the paper's experiments, or a comparison of variants, over seeds",
        description=f"Experiments: {names}. Runs in parallel, resumable; writes DIR/runs, "
                    f"DIR/tables, DIR/figures.")
    e.add_argument("name", metavar="NAME", help=f"one of: {names}")
    e.add_argument("scenarios", nargs="*", metavar="SCENARIO",
                   help="compare: scenario YAML files")
    e.add_argument("--seeds", default=None,
                   help="e.g. 0-9, 3 or 0,2,5 (default 0-19 for convergence, else 0-9)")
    e.add_argument("--jobs", default=None, help="parallel runs (default: every core)")
    e.add_argument("--out", default=None, help="output directory (default experiments/NAME)")
    e.add_argument("--quick", action="store_true",
                   help="tiny K and N: a smoke test of the whole pipeline, not a result")
    e.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="compare: a variant (repeat); NAME alone: a preset "
                        "(default, ppc, lin, none)")
    e.add_argument("--variants", default=None, metavar="FILE",
                   help="compare: YAML/JSON mapping of variant names to settings")
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting in every run (a variant's own value wins)")
    e.add_argument("--cost-target", type=float, default=None,
                   help="compare: count the iterations until the mean cost <= this")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_experiment)


def cmd_experiment(args) -> int:
    if args.name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {args.name!r}; known: {sorted(EXPERIMENTS)}")
    seeds = None if args.seeds is None else parse_seeds(args.seeds)
    jobs = parse_jobs(args.jobs)
    variants = [parse_variant(v) for v in args.variant]
    if args.variants:
        variants += load_variants_file(args.variants)
    common = {}
    for item in args.set:
        common.update(parse_assignments(item, f"--set {item!r}"))
    for path in args.scenarios:
        if not Path(path).is_file():
            raise ConfigError(f"scenario file {path!r} does not exist")
    try:
        res = run_experiment(args.name, seeds=seeds, jobs=jobs, out=args.out, quick=args.quick,
                             scenarios=args.scenarios, variants=unique_variants(variants),
                             common=common, cost_target=args.cost_target, quiet=args.quiet,
                             argv={k: v for k, v in vars(args).items() if k != "func"})
    except KeyboardInterrupt:
        print("\ninterrupted: the finished runs are kept; rerun the same command to resume",
              file=sys.stderr)
        return 130
    print(res["markdown"])
    print(f"\n{len(res['computed'])} run(s) computed, {len(res['reused'])} reused, "
          f"{res['wall_s']:.1f} s; {res['out']}/tables: "
          f"{', '.join(sorted({p.stem for p in res['tables']}))}; "
          f"figures: {', '.join(p.name for p in res['figures'])}")
    return 0

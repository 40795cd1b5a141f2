"""The ``experiment`` subcommand of ``stl-pi2``: argument parsing and reporting.

Registering it imports nothing heavy (the other subcommands start as fast as before); the
experiments are imported when the subcommand runs.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import ConfigError

#: The experiments, as ``catalog.EXPERIMENTS`` names them (a test keeps the two equal).
NAMES = ("convergence", "noise", "three-robots", "compare", "robustness")


def add_parser(subparsers) -> None:
    """Register ``experiment`` on the ``stl-pi2`` subparsers (cli.build_parser)."""
    names = ", ".join(NAMES)
    e = subparsers.add_parser(
        "experiment", help="the paper's experiments, or a comparison of variants, over seeds",
        description=f"Experiments: {names}. Runs in parallel, resumable; writes DIR/runs, "
                    f"DIR/tables, DIR/figures.")
    e.add_argument("name", metavar="NAME", help=f"one of: {names}")
    e.add_argument("scenarios", nargs="*", metavar="SCENARIO",
                   help="compare: scenario YAML files")
    e.add_argument("--seeds", default=None, metavar="0-9",
                   help="e.g. 0-9, 3 or 0,2,5 (default 0-19 for convergence, else 0-9)")
    e.add_argument("--jobs", default=None, metavar="J", help="parallel runs (default: every core)")
    e.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default experiments/NAME)")
    e.add_argument("--quick", action="store_true",
                   help="tiny K and N: a smoke test of the whole pipeline, not a result")
    e.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="compare: a variant (repeat); NAME alone: a preset "
                        "(default, ppc, lin, none)")
    e.add_argument("--variants", default=None, metavar="FILE",
                   help="compare: YAML/JSON mapping of variant names to settings")
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting in every run (a variant's own value wins)")
    e.add_argument("--cost-target", default=None, metavar="C",
                   help="compare: count the iterations until the mean cost <= this")
    e.add_argument("--eval-runs", default="0", metavar="R",
                   help="compare: run each learned policy R times with the scenario's noise "
                        "(tables/evaluation)")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_experiment)


def cmd_experiment(args) -> int:
    if args.name not in NAMES:
        raise ConfigError(f"unknown experiment {args.name!r}; known: {sorted(NAMES)}")
    from .driver import run_experiment
    from .spec import (load_variants_file, parse_assignments, parse_jobs, parse_seeds,
                       parse_variant, unique_variants)

    seeds = None if args.seeds is None else parse_seeds(args.seeds)
    jobs = parse_jobs(args.jobs)
    try:
        eval_runs = int(args.eval_runs)
    except ValueError:
        raise ConfigError(f"--eval-runs {args.eval_runs!r}: expected a number of noisy runs "
                          f">= 0") from None
    try:
        cost_target = None if args.cost_target is None else float(args.cost_target)
    except ValueError:
        raise ConfigError(f"--cost-target {args.cost_target!r}: expected a cost") from None
    variants = [parse_variant(v) for v in args.variant]
    if args.variants:
        variants += load_variants_file(args.variants)
    common = {}
    for item in args.set:
        common.update(parse_assignments(item, f"--set {item!r}"))
    for path in args.scenarios:
        if not Path(path).is_file():
            raise ConfigError(f"scenario file {path!r} does not exist")
    from ..recording import install_sigterm_handler
    install_sigterm_handler()        # SIGTERM unwinds too: joblib stops its workers
    try:
        res = run_experiment(args.name, seeds=seeds, jobs=jobs, out=args.out, quick=args.quick,
                             scenarios=args.scenarios, variants=unique_variants(variants),
                             common=common, cost_target=cost_target,
                             eval_runs=eval_runs, quiet=args.quiet,
                             argv={k: v for k, v in vars(args).items() if k != "func"})
    except (KeyboardInterrupt, SystemExit) as e:
        print("\ninterrupted: the finished runs are kept; rerun the same command to resume",
              file=sys.stderr)
        return 130 if isinstance(e, KeyboardInterrupt) else e.code
    print(res["markdown"])
    print(f"\n{len(res['computed'])} run(s) computed, {len(res['reused'])} reused, "
          f"{res['wall_s']:.1f} s; {res['out']}/tables: "
          f"{', '.join(sorted({p.stem for p in res['tables']}))}; "
          f"figures: {', '.join(p.name for p in res['figures'])}")
    return 0

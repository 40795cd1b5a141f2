"""Plan, sweep and report one experiment (``run_experiment``); see the package docstring."""


from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

from ..errors import ConfigError
from .catalog import EXPERIMENTS, Options
from .spec import Variant, parse_seeds
from .sweep import run_sweep, spec_dict

__all__ = ["EXPERIMENTS", "run_experiment"]


def run_experiment(name: str, *, seeds=None, jobs: int | None = None, out=None,
                   quick: bool = False, scenarios=(), variants: list[Variant] | None = None,
                   common: dict | None = None, cost_target: float | None = None,
                   eval_runs: int = 0, quiet: bool = True, argv=None) -> dict:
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
    scenarios, variants, common, cost_target, eval_runs
        ``compare``'s scenario files and variants; ``--set`` overrides for every run; the
        cost whose first crossing by the mean curve is counted; the noisy runs of each
        learned policy (``compare``; 0: none).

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
    if (scenarios or variants or eval_runs) and not exp.takes_scenarios:
        raise ConfigError(f"experiment {name}: scenario files, --variant(s) and --eval-runs "
                          f"are for 'compare'; {name} has its own")
    if isinstance(eval_runs, bool) or not isinstance(eval_runs, int) or eval_runs < 0:
        raise ConfigError(f"--eval-runs {eval_runs!r}: expected a number of noisy runs >= 0")
    seeds = parse_seeds(exp.default_seeds) if seeds is None else list(seeds)
    if not seeds:
        raise ConfigError("--seeds: no seeds given")
    opts = Options(seeds=seeds, quick=quick, common=dict(common or {}),
                   scenarios=[str(s) for s in scenarios], variants=list(variants or []),
                   cost_target=cost_target, eval_runs=eval_runs)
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
    with (out / "invocations.jsonl").open("a") as f:     # every call, the latest one above
        f.write(json.dumps({k: meta[k] for k in ("arguments", "seeds", "jobs", "quick",
                                                 "sweep_s", "wall_s", "machine")}
                           | {"finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                              "computed": len(meta["computed"]),
                              "reused": len(meta["reused"])}) + "\n")
    return {**rep, "computed": sweep["computed"], "reused": sweep["reused"], "wall_s": wall,
            "out": out, "records": {(ln.scenario, ln.variant.name): ln.records(sweep["records"])
                                    for ln in lines}}


def _load():
    try:
        return list(os.getloadavg())
    except OSError:                                   # pragma: no cover (not on Linux)
        return None

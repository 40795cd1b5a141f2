"""Running many independent training runs: in parallel, resumable, one JSON file per run.

``run_sweep(specs, runs_dir, jobs)`` skips every spec whose ``runs_dir/<key>.json`` exists
and hands the others to ``joblib.Parallel``: the loky process pool by default, or whatever
backend the caller made active with ``joblib.parallel_config`` (Dask, Ray: see
``docs/results.md``, *On a cluster*), since no backend is named here. Each run is a call of
the top-level function ``compute_run(spec, runs_dir)``, which limits the compiled kernels and
BLAS to one thread (the jobs share the cores, not the runs' insides), trains, optionally
evaluates, and writes its record atomically (a temporary file, then ``os.replace``) before it
returns. So a killed sweep loses at most the runs in flight, and a rerun computes only what
is missing. The parent writes the record too if it is missing (a cluster without a shared
file system).

Record (``DIR/runs/<key>.json``)::

    key, scenario, scenario_file, variant, base_law, settings, seed, eval_runs,
    package_version, wall_s,
    rho_min, K, N, history: [{iteration, cost, robustness, lam, ...}] (runner.Trainer's),
    final: {cost, robustness, subtask_robustness},
    theta: T x m, the learned feedforward increments (runner.TrainResult.theta),
    x_final: (T+1) x n states of the learned mean policy (noise-free),
    evaluation: {runs, seed, cost_mean, cost_std, robustness_mean, robustness_std,
                 satisfied_frac, cost, robustness, x: runs x (T+1) x n}   (eval_runs > 0)
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .._version import __version__
from ..training.runner import evaluate, one_thread, train
from ..scenario.loader import Scenario
from .spec import RunSpec, canonical_scenario


def write_json_atomic(path: Path, data) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=None, separators=(",", ":")))
    os.replace(tmp, path)


def compute_run(spec: RunSpec, runs_dir: str | None = None) -> dict:
    """Train (and evaluate) one run; write ``runs_dir/<key>.json`` if given; return the record."""
    t0 = time.perf_counter()
    scenario = Scenario.from_dict(canonical_scenario(spec.scenario_text, spec.scenario_file),
                                  source=spec.scenario_file)
    with one_thread():
        res = train(scenario, base_law=spec.base_law, seed=spec.seed, **spec.settings)
        ev = None
        if spec.eval_runs:
            ev = evaluate(scenario, res.theta, base_law=spec.base_law, runs=spec.eval_runs,
                          seed=spec.seed, trajectories=True)
            ev["x"] = ev["x"].tolist()
        deployment = None
        if spec.deploy_runs:
            dep = Scenario.from_dict(canonical_scenario(spec.deploy_text, spec.scenario_file))
            deployment = deployment_runs(scenario, dep, res.theta, spec.base_law,
                                         spec.deploy_runs)
    record = {"key": spec.key, "scenario": spec.scenario_name,
              "scenario_file": spec.scenario_file, "variant": spec.variant,
              "base_law": spec.base_law, "settings": spec.settings, "seed": spec.seed,
              "eval_runs": spec.eval_runs, "package_version": __version__,
              "rho_min": scenario.rho_min, "K": res.pi2_config.iterations,
              "N": res.pi2_config.samples, "history": res.history, "final": res.final,
              "theta": np.asarray(res.theta).tolist(),
              "x_final": np.asarray(res.trajectory[0]).tolist(), "evaluation": ev,
              **({} if deployment is None else {"deployment": deployment}),
              "wall_s": time.perf_counter() - t0}
    if runs_dir is not None:
        try:
            write_json_atomic(Path(runs_dir) / f"{spec.key}.json", record)
        except OSError:              # a cluster worker that cannot write there: the parent will
            pass
    return record


def conditions_of(scenario) -> dict:
    """The conditions a policy is judged under: none, each of the scenario's ``deployment:``
    disturbances alone (those it has), and all of them (``deployment``), by name.
    """
    from ..core.conditions import Conditions

    d = scenario.deployment
    out = {"nominal": Conditions()}
    if d.latency > 0:
        out["latency"] = Conditions(latency=d.latency)
    if not Conditions(noise_std=d.noise_std).nominal:
        out["noise"] = Conditions(noise_std=d.noise_std)
    if d.start_offset > 0:
        out["start_offset"] = Conditions(start_offset=d.start_offset)
    out["deployment"] = d
    return out


def deployment_runs(scenario, deploy, theta, base_law: str, runs: int) -> dict:
    """``evaluate`` (seed 0, as ``stl-pi2 evaluate``) under each of ``conditions_of(deploy)``:
    every statistic and the robustness of every run, by condition name. The rollouts are the
    training ``scenario``'s (its base law and funnels); ``deploy`` scores them (its task,
    cost and ``rho_min``).
    """
    out = {}
    for name, c in conditions_of(deploy).items():
        ev = evaluate(scenario, theta, base_law=base_law, runs=runs, seed=0, conditions=c,
                      judge=deploy)
        ev.pop("cost")
        out[name] = ev
    return out


def load_record(runs_dir: Path, key: str) -> dict | None:
    """The record of ``key``, or None if there is none (or it is unreadable)."""
    path = Path(runs_dir) / f"{key}.json"
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _progress(total: int, initial: int, quiet: bool):
    if quiet:
        return None
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, unit="run", dynamic_ncols=True, file=sys.stderr)


def _return_as() -> str:
    """Results as they finish where joblib can (>= 1.4), else in order (1.3, Ubuntu 24.04)."""
    import joblib

    major, minor = (int(p) for p in joblib.__version__.split(".")[:2])
    return "generator_unordered" if (major, minor) >= (1, 4) else "generator"


def run_sweep(specs: list[RunSpec], runs_dir, jobs: int | None = None, *,
              quiet: bool = False) -> dict:
    """Compute every spec without a record in ``runs_dir``; return the records by key.

    Parameters
    ----------
    specs : list of RunSpec
        Specs sharing a key are one run.
    runs_dir : path
    jobs : int or None
        Parallel runs; None uses every core (joblib's ``n_jobs=-1``; with a Dask or Ray
        backend, every worker).
    quiet : bool
        No progress bar.

    Returns
    -------
    dict
        ``{"records": {key: record}, "computed": [keys], "reused": [keys]}``.
    """
    from joblib import Parallel, delayed

    runs_dir = Path(runs_dir)
    runs_dir.mkdir(parents=True, exist_ok=True)
    unique = list({s.key: s for s in specs}.values())
    records, todo = {}, []
    for s in unique:
        rec = load_record(runs_dir, s.key)
        if rec is None:
            todo.append(s)
        else:
            records[s.key] = rec
    reused = sorted(records)
    bar = _progress(len(unique), len(records), quiet)
    try:
        if todo:
            par = Parallel(n_jobs=-1 if jobs is None else jobs, return_as=_return_as())
            for rec in par(delayed(compute_run)(s, str(runs_dir)) for s in todo):
                if load_record(runs_dir, rec["key"]) is None:     # no shared file system
                    write_json_atomic(runs_dir / f"{rec['key']}.json", rec)
                records[rec["key"]] = rec
                if bar is not None:
                    bar.set_postfix(last=f"{rec['variant']} s{rec['seed']}")
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return {"records": records, "computed": sorted(s.key for s in todo), "reused": reused}


def spec_dict(spec: RunSpec) -> dict:
    """A spec as JSON (without the scenario text)."""
    d = asdict(spec)
    d.pop("scenario_text")
    return d

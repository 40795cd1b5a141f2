"""``stl-pi2``: the method in one process, without ROS.

Commands::

    stl-pi2 train CONFIG [--base-law ppc|lin|none] [--seed S] [--iterations K] [--samples N]
                         [--out DIR] [--record-every E] [--quiet] [--set KEY=VALUE ...]
                         [--resume RUN_DIR]
    stl-pi2 evaluate DIR [--runs R] [--seed S] [--deployment] [--latency S] [--noise STD]
                         [--start-offset R] [--replan [--replan-period S ...]]
    stl-pi2 inspect FILE.mcap
    stl-pi2 plot RUN_DIR [--out DIR]
    stl-pi2 check CONFIG
    stl-pi2 scenario NAME --robots M --out FILE
    stl-pi2 keystore DIR SCENARIO [--shards S] [--robots-per-process R[,R...]] [--domain-id D]
    stl-pi2 experiment NAME [SCENARIO ...] [--seeds 0-9] [--jobs J] [--out DIR] [--quick] ...

``--set`` overrides any PI^2 setting (``iterations``, ``samples``, ``elite``, ``h``,
``cov_init``, ``cov_min``, ``lam_schedule``, ``lam_start``, ``lam_end``, ``nesterov``,
``nesterov_restart``, ``cov_center``, ``sample_cov``, ``train_under``, ``risk_draws``,
``risk_quantile``, ...); values are read as YAML 1.2 (``--set cov_min=2e-7``). ``evaluate``'s
``--deployment``, ``--latency``, ``--noise`` and ``--start-offset`` judge the policy under
deployment conditions (docs/robustness.md). Every other setting is the scenario's; ``summary.json``
records where each one came from.

``keystore`` makes (or completes) the SROS2 keystore DIR for the scenario's robots: an enclave
per node of both launch files (``security:=true``), each allowed exactly its topics and
services, one per process of ``robots_per_process:=R`` for each R of ``--robots-per-process``,
and the ``observer`` and ``operator`` enclaves of a user's tools (``security/permissions.py``;
needs ROS 2's sros2, docs/faults.md, *SROS2*).

``--resume RUN_DIR`` continues an interrupted run from its last complete iteration (its
``checkpoint.npz``) and ends with the same bits as a run that was not interrupted: give the
command that started it (the same CONFIG and settings, else it is refused naming what differs).

Bad input ends with one line ``stl-pi2: error: ...`` on stderr and exit code 2, before
anything is written.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ._version import __version__
from .scenario import yaml12
from .errors import ConfigError, RecordingError
from .scenario.loader import load_scenario

DEFAULT_CONFIG = "config/consensus.yaml"


def _parse_set(items) -> dict:
    """``--set KEY=VALUE`` items as a mapping; values are parsed as YAML 1.2 scalars."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise ConfigError(f"--set {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        k = k.strip()
        value = yaml12.load_value(v, f"--set {it!r}")
        if k in out and out[k] != value:
            raise ConfigError(f"--set {k} given twice ({out[k]!r} and {value!r}); give it once")
        out[k] = value
    return out


def _overrides(args) -> tuple[dict, dict]:
    """Return the PI^2 overrides of ``--set`` and the flags, and where each came from.

    ``--iterations N`` is ``--set iterations=N`` (likewise ``--samples``); giving both with
    different values is an error.
    """
    overrides = _parse_set(args.set)
    sources = {k: "--set" for k in overrides}
    for flag in ("iterations", "samples"):
        v = getattr(args, flag)
        if v is None:
            continue
        if flag in overrides and overrides[flag] != v:
            raise ConfigError(f"--{flag} {v} and --set {flag}={overrides[flag]!r} disagree; "
                              f"give one")
        overrides[flag] = v
        sources[flag] = f"--{flag}"
    return overrides, sources


def _progress(total: int, quiet: bool):
    if quiet:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="it", dynamic_ncols=True, file=sys.stderr)


def cmd_train(args) -> int:
    from .training.runlog import RunRecorder
    from .training.runner import Trainer, run
    from .signals import install_sigterm_handler

    scenario = load_scenario(args.config)
    overrides, sources = _overrides(args)
    for flag, given in (("base_law", args.base_law), ("seed", args.seed),
                        ("record_every", args.record_every)):
        if given is not None:
            sources[flag] = "--" + flag.replace("_", "-")
    # everything is validated (settings, memory) before the run directory is created
    trainer = Trainer(scenario, base_law=args.base_law, seed=args.seed or 0, **overrides)
    if args.resume is not None and args.out is not None and Path(args.out) != Path(args.resume):
        raise ConfigError(f"--out {args.out} and --resume {args.resume} differ; --resume "
                          f"writes into the run directory it resumes")
    out = Path(args.resume or args.out
               or f"runs/{scenario.name}-{trainer.law.kind}-s{trainer.seed}")
    if args.resume is not None and not out.is_dir():
        raise ConfigError(f"--resume {out}: not a directory")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    recorder = RunRecorder(out, trainer, record_every=args.record_every, sources=sources,
                           resume=args.resume is not None)
    install_sigterm_handler()
    if not args.quiet:
        print(f"scenario {scenario.name}: {scenario.stl}", file=sys.stderr)
        print(f"base law {trainer.law.kind}, seed {trainer.seed}, K={trainer.K}, "
              f"N={trainer.config.samples}, T={scenario.T}; writing {out}", file=sys.stderr)
        if args.resume is not None:
            print(f"resuming at batch {trainer.next_index} of {trainer.K + 1}", file=sys.stderr)
    bar = _progress(trainer.K + 1, args.quiet)
    if bar is not None:
        bar.update(trainer.next_index - 1)

    def on_batch(trainer, batch, x, u, entry):
        recorder.on_entry(trainer, batch, x, u, entry)
        if bar is not None:
            bar.set_postfix(cost=f"{entry['cost']:.3f}", rho=f"{entry['robustness']:.4f}",
                            lam=f"{entry['lam']:.3g}")
            bar.update(1)

    status = "interrupted"
    try:
        run(trainer, on_batch)
        status = "finished"
    except KeyboardInterrupt:
        print("\ninterrupted: keeping what was recorded", file=sys.stderr)
    except Exception:
        status = "failed"                # an episode that could not be written, say
        raise
    finally:
        if bar is not None:
            bar.close()
        recorder.close(status)
    if status != "finished":
        return 130
    final = trainer.history[-1]
    ok = final["robustness"] >= scenario.rho_min
    print(json.dumps({"run_dir": str(out), "cost": final["cost"],
                      "robustness": final["robustness"], "rho_min": scenario.rho_min,
                      "satisfied": bool(ok), "wall_s": round(final["wall_s"], 3),
                      "episodes": len(recorder.episodes)}, indent=1))
    return 0


def _load_run(run_dir: Path):
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise ConfigError(
            f"{run_dir}: no summary.json; is this a run directory of 'stl-pi2 train'?")
    try:
        summary = json.loads(summary_path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise RecordingError(f"{summary_path}: not valid JSON ({e})") from None
    if not isinstance(summary, dict) or "base_law" not in summary:
        raise RecordingError(f"{summary_path}: not the summary of a run (no 'base_law')")
    cfg = run_dir / "scenario.yaml"
    if not cfg.is_file():
        cfg = Path(summary.get("scenario_file") or "")
    scenario = load_scenario(cfg)
    try:
        theta = np.load(run_dir / "theta.npz")["theta"]
    except (OSError, ValueError, KeyError) as e:
        raise RecordingError(f"{run_dir / 'theta.npz'}: cannot read theta ({e})") from None
    if theta.shape != (scenario.T, scenario.m):
        raise RecordingError(f"{run_dir / 'theta.npz'}: theta has shape {theta.shape}, the "
                             f"scenario needs ({scenario.T}, {scenario.m})")
    return summary, scenario, theta


def deployment_conditions(scenario, *, deployment=False, latency=None, noise=None,
                          start_offset=None):
    """The ``Conditions`` of ``stl-pi2 evaluate``'s flags, or None for the plain evaluation.

    ``--deployment`` starts from the scenario's ``deployment:`` section, else from the
    scenario's process noise with no latency and no offset; ``--latency``, ``--noise`` and
    ``--start-offset`` replace one value each. Errors name the flag, on one line.
    """
    from .core.conditions import Conditions
    from .training.deployment import nominal_conditions

    if not deployment and latency is None and noise is None and start_offset is None:
        return None
    if deployment:
        if scenario.deployment is None:
            raise ConfigError(f"--deployment: the scenario {scenario.source or scenario.name} has "
                              f"no deployment: section (give --latency, --noise, --start-offset)")
        base = scenario.deployment
    else:
        base = nominal_conditions(scenario)
    values = base.as_dict()
    for key, flag, v in (("latency", "--latency", latency), ("noise_std", "--noise", noise),
                         ("start_offset", "--start-offset", start_offset)):
        if v is None:
            continue
        if isinstance(v, str):
            v = yaml12.load(v, f"{flag} {v}")
        values[key] = v
        try:
            Conditions(**values).check(scenario.dt, scenario.R)
        except ConfigError as e:
            raise ConfigError(f"{flag} {v}: {e}") from None
    return Conditions(**values).check(scenario.dt, scenario.R)


def cmd_evaluate(args) -> int:
    from .training.runner import evaluate

    run_dir = Path(args.dir)
    if args.runs < 1:
        raise ConfigError(f"--runs {args.runs}: expected an integer >= 1")
    summary, scenario, theta = _load_run(run_dir)
    conditions = deployment_conditions(scenario, deployment=args.deployment,
                                       latency=args.latency, noise=args.noise,
                                       start_offset=args.start_offset)
    if args.jobs is not None and (not args.replan or args.jobs < 1):
        raise ConfigError(f"--jobs {args.jobs}: expected an integer >= 1, with --replan (the "
                          f"runs without it are one vectorised batch)")
    if args.replan:
        from .deploy.closed_loop import evaluate_replan
        from .deploy.replan import ReplanSettings

        given = {k: getattr(args, k) for k in ("replan_period", "replan_iterations",
                                               "replan_samples", "replan_delay", "replan_cov",
                                               "replan_margin", "replan_lam",
                                               "replan_initial_iterations",
                                               "replan_initial_cov",
                                               "replan_refine_iterations")
                 if getattr(args, k) is not None}
        settings = ReplanSettings(**given)
        bar = _progress(args.runs, args.quiet)
        res = evaluate_replan(scenario, theta, base_law=summary["base_law"], runs=args.runs,
                              seed=args.seed, conditions=conditions, settings=settings,
                              learning=summary.get("learning", "central"),
                              progress=None if bar is None else (lambda i: bar.update(1)),
                              jobs=args.jobs or 1)
        if bar is not None:
            bar.close()
    else:
        res = evaluate(scenario, theta, base_law=summary["base_law"], runs=args.runs,
                       seed=args.seed, conditions=conditions)
    (run_dir / "evaluation.json").write_text(json.dumps(res, indent=1))
    print(format_evaluation(scenario, summary["base_law"], res))
    print(f"  saved {run_dir / 'evaluation.json'}")
    return 0


def format_evaluation(scenario, base_law: str, res: dict) -> str:
    """The printout of ``stl-pi2 evaluate``: every field of ``evaluation.json`` but the lists."""
    c = res["conditions"]
    noise = "with" if res["noise"] else "without"
    lines = [f"{scenario.name} ({base_law}), {res['runs']} runs {noise} noise: latency "
             f"{c['latency']} s "
             f"({res['latency_steps']} steps), noise_std {c['noise_std']} m/s, start_offset "
             f"{c['start_offset']} m"]
    n_bad = res["infeasible_at_start"]
    if n_bad:
        lines.append(f"  infeasible_at_start: {n_bad} draw(s) start violating an always-subtask "
                     f"(left out below)")
    if res["share_rho_min"] is None:
        lines.append("  no feasible run")
        return "\n".join(lines)
    q = res["rho_quantiles"]
    lines += [
        f"  cost        C   = {res['cost_mean']:.4f} +/- {res['cost_std']:.4f}",
        f"  robustness  rho = {res['robustness_mean']:.4f} +/- {res['robustness_std']:.4f}; "
        f"q05 {q['q05']:.4f}, q50 {q['q50']:.4f}, q95 {q['q95']:.4f}",
        f"  share_rho_min   = {100 * res['share_rho_min']:.1f}% (rho >= {scenario.rho_min})",
        f"  share_satisfied = {100 * res['share_satisfied']:.1f}% (rho >= 0)",
        f"  worst_subtask   = {res['worst_subtask']}"
        + ("" if res["worst_subtask"] is None else
           f" (rho_i < rho_min in {res['subtask_failures'][res['worst_subtask']]} runs)")]
    rp = res.get("replan")
    if rp:
        lat = rp["plan_latency_ms"]
        lines.append(f"  replanning every {rp['replan_period']} s ({rp['replan_iterations']} x "
                     f"{rp['replan_samples']} rollouts, margin {rp['margin']:g}): "
                     f"{rp['replans']:.1f} plans applied per run, "
                     f"{100 * rp['improved_share']:.0f}% of cycles improved the plan, "
                     f"plan latency median {lat['median']} ms, max {lat['max']} ms")
    return "\n".join(lines)


def cmd_inspect(args) -> int:
    from .recording import inspect_main

    print(inspect_main(args.file))
    return 0


def cmd_plot(args) -> int:
    from .plotting import plot_run

    for p in plot_run(args.run_dir, args.out):
        print(p)
    return 0


def cmd_check(args) -> int:
    s = load_scenario(args.config)
    x, u = s.rollout()
    sub = s.task.subtask_robustness(x)[0]
    print(f"{s.name}: {s.R} robot(s), dt={s.dt} s, T={s.T} steps, rho_min={s.rho_min}")
    print(f"task: {s.stl}")
    print(f"base law {s.base_law.kind} alone (theta = 0, no noise): "
          f"rho = {sub.min():.4f}, C = {float(s.cost(x, u)[0]):.4f}")
    for st, r in zip(s.subtasks, sub):
        print(f"  {st.name}: rho = {r:+.4f}  {st.formula.text}")
    return 0


def cmd_scenario(args) -> int:
    from .scenario.families import write

    path = write(args.name, args.robots, args.out)
    s = load_scenario(path)
    print(f"{path}: {s.name}, {s.R} robot(s), {len(s.subtasks)} subtasks")
    return 0


def cmd_keystore(args) -> int:
    from .security.keystore import make_keystore

    from .security.permissions import enclaves

    text = args.robots_per_process
    try:
        per_process = sorted({int(x) for x in text.split(",")})
    except ValueError:
        raise ConfigError(f"--robots-per-process {text!r}: expected integers >= 1, comma-"
                          f"separated (e.g. 1,3)") from None
    s = load_scenario(args.scenario)
    try:
        grants = make_keystore(args.dir, s.robots, shards=args.shards, per_process=per_process,
                               domain_id=args.domain_id)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    made = enclaves(grants)
    print(f"{args.dir}: {len(made)} enclaves for {s.name} (robots {', '.join(s.robots)}, "
          f"{args.shards} shard(s), robots per process {text}); policy "
          f"{Path(args.dir) / 'policy.xml'}")
    for e in made:
        print(f"  {e}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stl-pi2", description=__doc__.split("\n")[0])
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="learn a policy and record it")
    t.add_argument("config", nargs="?", default=DEFAULT_CONFIG,
                   help=f"scenario YAML (default {DEFAULT_CONFIG})")
    t.add_argument("--base-law", choices=["ppc", "lin", "none"], default=None,
                   help="base law (default: the scenario's)")
    t.add_argument("--seed", type=int, default=None, help="seed (default 0)")
    t.add_argument("--iterations", type=int, default=None,
                   help="K (default: the scenario's; same as --set iterations=K)")
    t.add_argument("--samples", type=int, default=None,
                   help="N (default: the scenario's; same as --set samples=N)")
    t.add_argument("--out", default=None, help="run directory (default runs/NAME-LAW-sSEED)")
    t.add_argument("--record-every", type=int, default=None,
                   help="record iterations 0, 1, every E-th and the last (-1: none)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a PI2 setting, e.g. --set nesterov=false")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="continue the interrupted run of RUN_DIR from its last complete "
                        "iteration (give the command that started it)")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("evaluate", help="run a learned policy R times with noise")
    e.add_argument("dir", help="run directory of 'stl-pi2 train'")
    e.add_argument("--runs", type=int, default=30)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--latency", default=None, metavar="S",
                   help="seconds (a whole number of steps): commands from the state d steps back")
    e.add_argument("--noise", default=None, metavar="STD",
                   help="velocity noise std in m/s, one value or [v1, v2, ...] per robot")
    e.add_argument("--start-offset", default=None, metavar="R",
                   help="metres: each start drawn uniformly in a disc of radius R")
    e.add_argument("--deployment", action="store_true",
                   help="the scenario's deployment: section (flags replace single values)")
    e.add_argument("--replan", action="store_true",
                   help="replan online in the simulated deployment (deploy.replan)")
    for flag, kind, text in (
            ("--replan-period", float, "seconds between cycles (default 0.2)"),
            ("--replan-iterations", int, "PI2 iterations per cycle (default 3)"),
            ("--replan-samples", int, "rollouts per iteration (default 50)"),
            ("--replan-delay", float, "seconds from poses to the plan's first step (0.05: "
             "virtual time, a plan arrives when it is due)"),
            ("--replan-cov", float, "per-step covariance of the samples (pi2.cov_init / 10)"),
            ("--replan-margin", float, "plan for rho >= rho_min + MARGIN (default 2 rho_min)"),
            ("--replan-lam", float, "penalty weight (default 100 pi2.lam_end)"),
            ("--replan-initial-iterations", int,
             "iterations of the cycle before the start (100)"),
            ("--replan-initial-cov", float,
             "per-step covariance of that cycle's samples (pi2.cov_init / 3)"),
            ("--replan-refine-iterations", int,
             "iterations of that cycle's refinement, its covariance halved after each that "
             "finds nothing better (100; 0: none)")):
        e.add_argument(flag, type=kind, default=None, help=text)
    e.add_argument("--jobs", type=int, default=None, metavar="J",
                   help="--replan: runs in J worker processes, one thread each (the same "
                   "results to the bit; default 1)")
    e.add_argument("--quiet", action="store_true", help="no progress bar (--replan)")
    e.set_defaults(func=cmd_evaluate)

    i = sub.add_parser("inspect", help="topics, counts and metadata of an episode MCAP")
    i.add_argument("file")
    i.set_defaults(func=cmd_inspect)

    pl = sub.add_parser("plot", help="PNG figures of a run directory")
    pl.add_argument("run_dir")
    pl.add_argument("--out", default=None, help="output directory (default RUN_DIR/plots)")
    pl.set_defaults(func=cmd_plot)

    c = sub.add_parser("check", help="validate a scenario and show the base law alone")
    c.add_argument("config")
    c.set_defaults(func=cmd_check)

    from .scenario.families import FAMILIES
    sc = sub.add_parser("scenario", help="write a scenario of a family parametric in the "
                                         "robot count")
    sc.add_argument("name", choices=sorted(FAMILIES), help="the family")
    sc.add_argument("--robots", type=int, required=True, metavar="M", help="robot count M")
    sc.add_argument("--out", required=True, help="scenario YAML file to write")
    sc.set_defaults(func=cmd_scenario)

    k = sub.add_parser("keystore", help="make the SROS2 keystore and permissions of a "
                                        "scenario's nodes (needs ROS 2's sros2)")
    k.add_argument("dir", help="keystore directory (created, or completed if it is one)")
    k.add_argument("scenario", help="scenario YAML: its robots name the enclaves")
    k.add_argument("--shards", type=int, default=1, help="simulators S of the training "
                   "graph (consensus.launch.py shards:=S; default 1)")
    k.add_argument("--robots-per-process", default="1", metavar="R[,R...]",
                   help="also the enclaves of the processes that share R robots' controllers "
                   "(robots_per_process:=R of both launch files; default 1: none)")
    k.add_argument("--domain-id", type=int, default=None, metavar="D",
                   help="the DDS domain the permissions allow (default ROS_DOMAIN_ID, else 0)")
    k.set_defaults(func=cmd_keystore)

    from .experiments import add_parser as add_experiment_parser
    add_experiment_parser(sub)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, RecordingError, OSError) as e:
        # one line, like argparse's own errors: the thing, the value, what was expected
        text = str(e) if not isinstance(e, OSError) or not e.filename else (
            f"{e.filename}: {e.strerror}")
        print(f"stl-pi2: error: {' '.join(text.split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""``stl-pi2``: the method in one process, without ROS.

Commands::

    stl-pi2 train CONFIG [--base-law ppc|lin|none] [--seed S] [--iterations K] [--samples N]
                         [--out DIR] [--record-every E] [--quiet] [--set KEY=VALUE ...]
    stl-pi2 evaluate DIR [--runs R] [--seed S]
    stl-pi2 inspect FILE.mcap
    stl-pi2 plot RUN_DIR [--out DIR]
    stl-pi2 check CONFIG

``--set`` overrides any PI^2 setting (``elite``, ``h``, ``cov_init``, ``cov_min``,
``lam_schedule``, ``lam_start``, ``lam_end``, ``nesterov``, ``nesterov_restart``,
``cov_center``, ``sample_cov``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .errors import ConfigError
from .scenario import load_scenario

DEFAULT_CONFIG = "config/consensus.yaml"


def _parse_set(items):
    import yaml

    out = {}
    for it in items or []:
        if "=" not in it:
            raise ConfigError(f"--set {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _progress(total: int, quiet: bool):
    if quiet:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="it", dynamic_ncols=True, file=sys.stderr)


def cmd_train(args) -> int:
    from .signals import install_sigterm_handler
    from .runlog import RunRecorder
    from .runner import Trainer, run

    scenario = load_scenario(args.config)
    overrides = _parse_set(args.set)
    overrides.update(iterations=args.iterations, samples=args.samples)
    trainer = Trainer(scenario, base_law=args.base_law, seed=args.seed, **overrides)
    out = Path(args.out or f"runs/{scenario.name}-{trainer.law.kind}-s{trainer.seed}")
    recorder = RunRecorder(out, trainer, record_every=args.record_every)
    install_sigterm_handler()
    if not args.quiet:
        print(f"scenario {scenario.name}: {scenario.stl}", file=sys.stderr)
        print(f"base law {trainer.law.kind}, seed {trainer.seed}, K={trainer.K}, "
              f"N={trainer.config.samples}, T={scenario.T}; writing {out}", file=sys.stderr)
    bar = _progress(trainer.K + 1, args.quiet)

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
        raise ConfigError(f"{run_dir}: no summary.json; is this a run directory of 'stl-pi2 train'?")
    summary = json.loads(summary_path.read_text())
    cfg = run_dir / "scenario.yaml"
    if not cfg.is_file():
        cfg = Path(summary.get("scenario_file") or "")
    scenario = load_scenario(cfg)
    theta = np.load(run_dir / "theta.npz")["theta"]
    return summary, scenario, theta


def cmd_evaluate(args) -> int:
    from .runner import evaluate

    run_dir = Path(args.dir)
    summary, scenario, theta = _load_run(run_dir)
    res = evaluate(scenario, theta, base_law=summary["base_law"], runs=args.runs, seed=args.seed)
    (run_dir / "evaluation.json").write_text(json.dumps(res, indent=1))
    noise = "with" if res["noise"] else "without"
    print(f"{scenario.name} ({summary['base_law']}), {args.runs} runs {noise} noise:")
    print(f"  cost        C   = {res['cost_mean']:.4f} +/- {res['cost_std']:.4f}")
    print(f"  robustness  rho = {res['robustness_mean']:.4f} +/- {res['robustness_std']:.4f}")
    print(f"  rho >= rho_min ({scenario.rho_min}) in {100 * res['satisfied_frac']:.0f}% of runs")
    print(f"  saved {run_dir / 'evaluation.json'}")
    return 0


def cmd_inspect(args) -> int:
    from .recording import format_inspection, inspect

    print(format_inspection(inspect(args.file)))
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
    for i, (st, r) in enumerate(zip(s.subtasks, sub)):
        print(f"  phi{i + 1}: rho = {r:+.4f}  {st.formula.text}")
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
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--iterations", type=int, default=None, help="K (default: the scenario's)")
    t.add_argument("--samples", type=int, default=None, help="N (default: the scenario's)")
    t.add_argument("--out", default=None, help="run directory (default runs/NAME-LAW-sSEED)")
    t.add_argument("--record-every", type=int, default=None,
                   help="record iterations 0, 1, every E-th and the last (-1: none)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a PI2 setting, e.g. --set nesterov=false")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("evaluate", help="run a learned policy R times with noise")
    e.add_argument("dir", help="run directory of 'stl-pi2 train'")
    e.add_argument("--runs", type=int, default=30)
    e.add_argument("--seed", type=int, default=0)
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
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, FileNotFoundError) as e:
        print(f"stl-pi2: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

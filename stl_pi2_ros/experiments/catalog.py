"""The experiments: which runs each makes, and the tables and figures it draws from them.

==============  =========================================================================
name            what
==============  =========================================================================
convergence     Fig. 3: simple navigation, PPC against LIN; Nesterov on/off, N in
                {20, 50, 100}, C_min in {2e-5, 2e-4, 2e-3}; 20 seeds. Mean cost and
                robustness per iteration with a ± std band; iterations until the mean cost
                <= 4.5 s and until the mean robustness >= rho_min.
noise           Fig. 4: noisy navigation; PPC and LIN learned, each then run 30 times with
                noise. Mean ± std of cost and robustness beside the paper's; the 30 runs
                with the 2-std ellipses of a Gaussian fitted at each time.
three-robots    Figs. 5 and 6: PPC with the shipped settings, LIN with tenfold C_0 and K =
                200; seeds 0-9. Median, min and max of final cost and robustness, the
                share of seeds meeting rho_min, convergence bands, trajectory figures.
compare         Any scenario file(s) x any variants x seeds: the same tables and figures.
robustness      Issue #16: nominal, margin and deployment-trained policies of the three
                robots and the navigation task, each run 1000 times under latency, noise
                and start offsets (``experiments.robustness``).
==============  =========================================================================

Every experiment writes ``tables/summary.{csv,json}`` (one row per scenario and variant, see
``tables.SUMMARY_COLUMNS``), ``tables/curves.{csv,json}`` (mean and std per iteration) and
its own table, and ``figures/*.png``. An ``Experiment`` is a ``plan`` (the lines: one
scenario and variant each, over the seeds) and a ``report`` (tables and figures from the
records); the sweep between them is ``sweep.run_sweep``.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from ..scenario.loader import load_scenario
from . import figures
from .base import Experiment, Line, Options, config_dir  # noqa: F401 (re-exported)
from .robustness import Robustness
from .spec import Variant
from .tables import (SUMMARY_COLUMNS, evaluation_row, evaluation_seed_rows, markdown, never, pm,
                     summary_row, write_table)


#: The paper's reported numbers (the captions of Figs. 2, 4 and 6; docs/decisions.md).
PAPER = {
    "navigation": {"cost": 4.50, "rho": 0.046},
    "noise": {"lin": {"cost_mean": 4.697, "cost_std": 0.229, "rho_mean": 0.104, "rho_std": 0.070},
              "ppc": {"cost_mean": 4.553, "cost_std": 0.256, "rho_mean": 0.054, "rho_std": 0.018}},
    "three-robots": {"initial": {"rho": -2.39, "cost": 4.87},
                     "ppc": {"rho": 0.020, "cost": 8.01}, "lin": {"rho": -0.041, "cost": 11.37}},
}


def _median_seed(records: list[dict]) -> dict:
    """Return the record of the seed with the median final cost (the lower of an even count)."""
    order = sorted(records, key=lambda r: (r["final"]["cost"], r["seed"]))
    return order[(len(order) - 1) // 2]


def _summary_markdown(rows) -> str:
    return markdown(rows, [
        ("scenario", "scenario"), ("variant", "variant"), ("law", "base_law"),
        ("seeds", "seeds"), ("K × N", lambda r: f"{r['K']} × {r['N']}"),
        ("final C: median [min, max]",
         lambda r: f"{r['cost_median']:.3f} [{r['cost_min']:.3f}, {r['cost_max']:.3f}]"),
        ("final ρ: median [min, max]",
         lambda r: f"{r['rho_median']:.4f} [{r['rho_min_seed']:.4f}, {r['rho_max_seed']:.4f}]"),
        ("seeds with ρ ≥ ρ_min", lambda r: f"{r['share_rho_min']:.0%}"),
        ("iterations until mean C ≤ target",
         lambda r: "—" if r["cost_target"] is None else never(r["iters_to_cost_target"])),
        ("iterations until mean ρ ≥ ρ_min", lambda r: never(r["iters_to_rho_min"]))])


def _evaluation_markdown(rows) -> str:
    return markdown(rows, [
        ("scenario", "scenario"), ("variant", "variant"), ("seeds", "seeds"),
        ("runs per seed", "runs_per_seed"),
        ("C: mean over runs, median over seeds [min, max]",
         lambda r: f"{r['cost_mean_median']:.3f} "
         f"[{r['cost_mean_min']:.3f}, {r['cost_mean_max']:.3f}]"),
        ("C std, median", lambda r: f"{r['cost_std_median']:.3f}"),
        ("ρ: mean over runs, median [min, max]", lambda r: f"{r['rho_mean_median']:.3f} "
         f"[{r['rho_mean_min']:.3f}, {r['rho_mean_max']:.3f}]"),
        ("ρ std, median", lambda r: f"{r['rho_std_median']:.3f}"),
        ("noisy runs with ρ ≥ ρ_min", lambda r: f"{r['pooled_satisfied_frac']:.0%}")])


def _curves_by_scenario(lines, by_key, out: Path, cost_target=None) -> list[Path]:
    paths = []
    for scen in dict.fromkeys(ln.scenario for ln in lines):
        mine = [ln for ln in lines if ln.scenario == scen]
        colors = [f"C{i % 10}" for i in range(len(mine))]
        panel = [(scen, [(ln.label, ln.records(by_key), c, "-") for ln, c in zip(mine, colors)])]
        rho_min = mine[0].records(by_key)[0]["rho_min"]
        fig = figures.plot_curve_panels(panel, rho_min, cost_target=cost_target)
        paths.append(figures.save(fig, out / "figures" / f"curves_{scen}.png"))
    return paths


# =============================================================================================
class Convergence(Experiment):
    name = "convergence"
    help = "Fig. 3: PPC against LIN on the simple navigation task, varying Nesterov, N, C_min"
    default_seeds = "0-19"
    COST_TARGET = 4.5
    #: (panel, [(label, slug, overrides)]); {} is the scenario as shipped (Nesterov on,
    #: N = 100, C_min = 2e-4), one run shared by all three panels
    SETTINGS = [
        ("Nesterov", [("on", "shipped", {}), ("off", "nesterov-off", {"nesterov": False})]),
        ("sample size N", [("N = 20", "N20", {"samples": 20}), ("N = 50", "N50", {"samples": 50}),
                           ("N = 100", "shipped", {})]),
        ("minimum covariance", [("C_min = 2e-5", "cmin-2e-5", {"cov_min": 2e-5}),
                                ("C_min = 2e-4", "shipped", {}),
                                ("C_min = 2e-3", "cmin-2e-3", {"cov_min": 2e-3})]),
    ]

    def plan(self, opts):
        variants = {}
        for _, values in self.SETTINGS:
            for _, slug, ov in values:
                for law in ("ppc", "lin"):
                    variants[f"{law}-{slug}"] = Variant(f"{law}-{slug}", {"base_law": law, **ov})
        return self.lines_of(config_dir() / "navigation.yaml", list(variants.values()), opts)

    def report(self, lines, by_key, out, opts):
        files, _ = self.common_tables(lines, by_key, out, self.COST_TARGET)
        by_name = {ln.variant.name: ln for ln in lines}
        rows, panels = [], []
        for title, values in self.SETTINGS:
            plot_lines = []
            for vi, (label, slug, _) in enumerate(values):
                for law in ("ppc", "lin"):
                    ln = by_name[f"{law}-{slug}"]
                    recs = ln.records(by_key)
                    r = summary_row(ln.scenario, ln.variant.name, recs, self.COST_TARGET)
                    r.update(setting=title, value=label)
                    rows.append(r)
                    plot_lines.append((f"{law.upper()}, {label}", recs, figures.LAW_COLORS[law],
                                       figures.LINE_STYLES[vi]))
            panels.append((title, plot_lines))
        cols = ["setting", "value"] + SUMMARY_COLUMNS
        files += write_table(out / "tables", "convergence", rows, cols)
        rho_min = rows[0]["rho_min"]
        fig = figures.plot_curve_panels(panels, rho_min, cost_target=self.COST_TARGET,
                                        cost_label="cost C [s]", rho_ylim=(-0.3, 0.12))
        figs = [figures.save(fig, out / "figures" / "convergence.png")]
        md = markdown(rows, [
            ("setting", lambda r: f"{r['setting']}: {r['value']}"),
            ("base law", lambda r: r["base_law"].upper()),
            ("final C (s)", lambda r: pm(r["cost_mean"], r["cost_std"])),
            ("final rho", lambda r: pm(r["rho_mean"], r["rho_std"], 4)),
            ("seeds meeting rho_min", lambda r: f"{r['share_rho_min']:.0%}"),
            ("iterations until mean C <= 4.5 s", lambda r: never(r["iters_to_cost_target"])),
            ("iterations until mean rho >= rho_min", lambda r: never(r["iters_to_rho_min"]))])
        paper = (f"paper (Fig. 2a, one PPC run; Fig. 3 shows curves only): C = "
                 f"{PAPER['navigation']['cost']:.2f} s, rho = {PAPER['navigation']['rho']}")
        return {"tables": files, "figures": figs, "markdown": md + "\n\n" + paper}


# =============================================================================================
class Noise(Experiment):
    name = "noise"
    help = "Fig. 4: PPC and LIN learned on the noisy navigation task, each run 30 times"
    EVAL_RUNS = 30

    def plan(self, opts):
        variants = [Variant("lin", {"base_law": "lin"}), Variant("ppc", {"base_law": "ppc"})]
        return self.lines_of(config_dir() / "navigation_noisy.yaml", variants, opts,
                             eval_runs=self.EVAL_RUNS)

    def report(self, lines, by_key, out, opts):
        files, _ = self.common_tables(lines, by_key, out)
        scen = load_scenario(lines[0].scenario_file)
        rows, per_seed, figs = [], [], []
        for ln in lines:
            recs = ln.records(by_key)
            law = recs[0]["base_law"]
            per_seed += evaluation_seed_rows(recs)
            ev = evaluation_row(ln.scenario, ln.variant.name, recs)
            paper = PAPER["noise"][law]
            rows.append({"base_law": law, "seeds": ev["seeds"],
                         "runs_per_seed": ev["runs_per_seed"],
                         "paper_cost_mean": paper["cost_mean"],
                         "paper_cost_std": paper["cost_std"],
                         "paper_rho_mean": paper["rho_mean"], "paper_rho_std": paper["rho_std"],
                         **{k: v for k, v in ev.items() if k not in ("scenario", "variant")}})
            fig = figures.noisy_runs(scen, recs[0])
            figs.append(figures.save(fig, out / "figures" / f"noise_{law}.png"))
        cols = list(rows[0])
        files += write_table(out / "tables", "noise", rows, cols)
        files += write_table(out / "tables", "noise_per_seed", per_seed, list(per_seed[0]))
        figs += _curves_by_scenario(lines, by_key, out)
        md = markdown(rows, [
            ("law", lambda r: r["base_law"].upper()),
            ("paper C", lambda r: pm(r["paper_cost_mean"], r["paper_cost_std"])),
            ("paper ρ", lambda r: pm(r["paper_rho_mean"], r["paper_rho_std"])),
            ("ours, seed %s: C" % rows[0]["first_seed"],
             lambda r: pm(r["first_cost_mean"], r["first_cost_std"])),
            ("ρ", lambda r: pm(r["first_rho_mean"], r["first_rho_std"])),
            ("all seeds: C mean, median [min, max]", lambda r: f"{r['cost_mean_median']:.3f} "
             f"[{r['cost_mean_min']:.3f}, {r['cost_mean_max']:.3f}]"),
            ("C std, median", lambda r: f"{r['cost_std_median']:.3f}"),
            ("ρ mean, median [min, max]", lambda r: f"{r['rho_mean_median']:.3f} "
             f"[{r['rho_mean_min']:.3f}, {r['rho_mean_max']:.3f}]"),
            ("ρ std, median [min, max]", lambda r: f"{r['rho_std_median']:.3f} "
             f"[{r['rho_std_min']:.3f}, {r['rho_std_max']:.3f}]"),
            ("noisy runs with ρ ≥ ρ_min", lambda r: f"{r['pooled_satisfied_frac']:.0%}")])
        return {"tables": files, "figures": figs, "markdown": md}


# =============================================================================================
class ThreeRobots(Experiment):
    name = "three-robots"
    help = "Figs. 5 and 6: the three robots, PPC (shipped) against LIN (C_0 x10, K = 200)"

    def plan(self, opts):
        path = config_dir() / "consensus.yaml"
        s = load_scenario(path)
        variants = [Variant("ppc", {"base_law": "ppc"}),
                    Variant("lin", {"base_law": "lin", "cov_init": 10 * s.pi2.cov_init,
                                    "iterations": 200})]
        labels = {"ppc": "PPC (shipped settings)", "lin": "LIN (C_0 x10, K = 200)"}
        return self.lines_of(path, variants, opts, labels=labels)

    def report(self, lines, by_key, out, opts):
        files, srows = self.common_tables(lines, by_key, out)
        scen = load_scenario(lines[0].scenario_file)
        x0, u0 = scen.rollout()
        rows = [{"case": "PPC, theta = 0 (base law alone)", "variant": "", "K": 0, "N": 0,
                 "paper_cost": PAPER["three-robots"]["initial"]["cost"],
                 "paper_rho": PAPER["three-robots"]["initial"]["rho"],
                 "cost_median": float(scen.cost(x0, u0)[0]), "cost_min": None, "cost_max": None,
                 "rho_median": float(scen.task.robustness(x0)[0]), "rho_min_seed": None,
                 "rho_max_seed": None, "share_rho_min": None, "seeds": ""}]
        figs = []
        for ln, s in zip(lines, srows):
            law = ln.variant.base_law
            rows.append({"case": ln.label, "variant": ln.variant.name, "K": s["K"], "N": s["N"],
                         "paper_cost": PAPER["three-robots"][law]["cost"],
                         "paper_rho": PAPER["three-robots"][law]["rho"],
                         **{k: s[k] for k in ("cost_median", "cost_min", "cost_max", "rho_median",
                                              "rho_min_seed", "rho_max_seed", "share_rho_min",
                                              "seeds")}})
            rec = _median_seed(ln.records(by_key))
            figs.append(figures.save(figures.initial_and_final(scen, rec),
                                     out / "figures" / f"trajectories_{law}.png"))
        cols = list(rows[0])
        files += write_table(out / "tables", "three_robots", rows, cols)
        figs += _curves_by_scenario(lines, by_key, out)
        opt = lambda v, f: "—" if v is None else format(v, f)   # noqa: E731
        md = markdown(rows, [
            ("case", "case"), ("K × N", lambda r: f"{r['K']} × {r['N']}" if r["K"] else "—"),
            ("paper", lambda r: f"ρ = {r['paper_rho']:.3f}, C = {r['paper_cost']:.2f}"),
            ("final C: median [min, max]", lambda r: f"{r['cost_median']:.3f}" + (
                "" if r["cost_min"] is None else f" [{r['cost_min']:.3f}, {r['cost_max']:.3f}]")),
            ("final ρ: median [min, max]", lambda r: f"{r['rho_median']:.4f}" + (
                "" if r["rho_min_seed"] is None
                else f" [{r['rho_min_seed']:.4f}, {r['rho_max_seed']:.4f}]")),
            ("seeds with ρ ≥ ρ_min", lambda r: opt(r["share_rho_min"], ".0%"))])
        return {"tables": files, "figures": figs, "markdown": md}


# =============================================================================================
class Compare(Experiment):
    name = "compare"
    help = "any scenario file(s) x any variants x seeds: the same tables and figures"
    takes_scenarios = True

    def plan(self, opts):
        if not opts.scenarios:
            raise ConfigError("experiment compare: give at least one scenario file, e.g. "
                              "'stl-pi2 experiment compare config/consensus.yaml --variant lin'")
        variants = opts.variants or [Variant("default", {})]
        lines = []
        for path in opts.scenarios:
            lines += self.lines_of(path, variants, opts, eval_runs=opts.eval_runs)
        files = {}
        for ln in lines:
            if files.setdefault(ln.scenario, ln.scenario_file) != ln.scenario_file:
                raise ConfigError(f"experiment compare: {files[ln.scenario]} and "
                                  f"{ln.scenario_file} both name the scenario {ln.scenario!r}")
        return lines

    def report(self, lines, by_key, out, opts):
        files, rows = self.common_tables(lines, by_key, out, opts.cost_target)
        figs = _curves_by_scenario(lines, by_key, out, opts.cost_target)
        scenarios = {}
        for ln in lines:
            scen = scenarios.setdefault(ln.scenario_file, load_scenario(ln.scenario_file))
            rec = _median_seed(ln.records(by_key))
            figs.append(figures.save(figures.initial_and_final(scen, rec), out / "figures" /
                                     f"trajectories_{ln.scenario}_{ln.variant.name}.png"))
        md = _summary_markdown(rows)
        if opts.eval_runs:
            ev = [evaluation_row(ln.scenario, ln.variant.name, ln.records(by_key)) for ln in lines]
            files += write_table(out / "tables", "evaluation", ev, list(ev[0]))
            md += "\n\n" + _evaluation_markdown(ev)
        return {"tables": files, "figures": figs, "markdown": md}


EXPERIMENTS = {e.name: e for e in (Convergence(), Noise(), ThreeRobots(), Compare(),
                                   Robustness())}

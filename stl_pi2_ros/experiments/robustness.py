"""``robustness``: policies judged under deployment conditions (issue #16's target table).

For each deployment scenario (``navigation_deploy.yaml``, ``consensus_deploy.yaml``) five
policies are learned over the seeds and each is run ``RUNS`` times (``stl-pi2 evaluate
--runs 1000``, seed 0) under every condition of ``sweep.conditions_of``: none, each of the
scenario's disturbances alone, and all of them (``deployment``):

==========  ===================================================================================
policy      how it is trained
==========  ===================================================================================
nominal     the paper's scenario file as shipped (``consensus.yaml``, ``navigation.yaml``)
margin      the same, trained for ``rho_min + delta`` (``MARGIN``: the file's ``rho_min``, so
            also its funnels' ``rho_min``, replaced); judged against the real ``rho_min``
deploy_     the deployment file's base law (its funnels and transforms) trained without the
nominal     conditions (``train_under: nominal``, one draw): what the base law alone gives
deploy_     the same base law trained under the conditions with a chance constraint
trained     (``train_under: deployment``, ``risk`` as in ``SCENARIOS``)
robust      the deployment file as shipped: whichever of the two meets the target
            (``navigation_deploy``: trained under the conditions; ``consensus_deploy``: not,
            docs/robustness.md says why); it shares its runs with that one (same run key)
==========  ===================================================================================

Tables: ``tables/robustness.{csv,json}`` (one row per scenario, condition and policy: medians
over the seeds of the shares, quantiles and costs), ``tables/robustness_targets.{csv,json}``
(the targets of the issue against the measured medians), and the common ``summary`` and
``curves``. Figures: ``figures/rho_<scenario>.png``, the distribution of ``rho`` of every run of
every seed under each condition, one policy against another; the curves of each training.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import numpy as np

from ..plotting import _new_figure
from . import figures
from .base import Experiment, Line, config_dir
from .spec import Variant, build_specs
from .tables import markdown, write_table

#: (paper file, deployment file, rho_min the margin policy is trained for, cost target,
#: the deploy_trained policy's settings)
#: cost target: ``("ratio", 1.15)`` is 1.15 x the nominal policy's mean C under the same
#: conditions; ``("seconds", 4.3)`` an absolute bound
SCENARIOS = (("navigation.yaml", "navigation_deploy.yaml", 0.10, ("seconds", 4.3),
              {"train_under": "deployment", "risk_draws": 4, "risk_quantile": 0.05}),
             ("consensus.yaml", "consensus_deploy.yaml", 0.04, ("ratio", 1.15),
              {"train_under": "deployment", "risk_draws": 2, "risk_quantile": 0.05}))
POLICIES = ("nominal", "margin", "deploy_nominal", "deploy_trained", "robust")
#: the deployment file trained without its conditions
DEPLOY_NOMINAL = {"train_under": "nominal", "risk_draws": 1}
RUNS = 1000
SHARE_TARGET = 0.95
COLORS = {"nominal": "tab:gray", "margin": "tab:blue", "deploy_nominal": "tab:green",
          "deploy_trained": "tab:purple", "robust": "tab:red"}

ROW_COLUMNS = ["scenario", "condition", "policy", "seeds", "runs_per_seed", "rho_min",
               "share_rho_min_median", "share_rho_min_min", "share_rho_min_max",
               "share_satisfied_median", "q05_median", "q50_median", "q95_median",
               "cost_mean_median", "cost_std_median", "train_cost_median", "infeasible_total",
               "worst_subtask"]
TARGET_COLUMNS = ["scenario", "share_target", "share_rho_min_median", "share_met",
                  "cost_target", "cost_mean_median", "nominal_cost_mean_median",
                  "nominal_train_cost_median", "cost_met", "margin_share_rho_min_median",
                  "margin_cost_mean_median", "nominal_share_rho_min_median",
                  "deploy_nominal_share_rho_min_median", "deploy_nominal_cost_mean_median",
                  "deploy_trained_share_rho_min_median", "deploy_trained_cost_mean_median"]


def margin_text(text: str, rho_min: float) -> str:
    """A scenario's YAML with ``rho_min: ...`` replaced and ``_margin`` added to its name."""
    text, n = re.subn(r"^rho_min:.*$", f"rho_min: {rho_min!r}", text, count=1, flags=re.M)
    text, m = re.subn(r"^name:\s*(\S+)\s*$", lambda g: f"name: {g[1]}_margin", text, count=1,
                      flags=re.M)
    if n != 1 or m != 1:                            # pragma: no cover (the shipped files)
        raise ValueError("scenario text without a top-level 'rho_min:' and 'name:' line")
    return text


class Robustness(Experiment):
    name = "robustness"
    help = "issue #16: nominal, margin and deployment-trained policies under latency, noise, offsets"

    def plan(self, opts):
        lines = []
        for paper, deploy, margin, _, trained in SCENARIOS:
            p, d = config_dir() / paper, config_dir() / deploy
            common = dict(opts.common)
            for policy, path, text, over in (
                    ("nominal", p, None, {}),
                    ("margin", p, margin_text(p.read_text(), margin), {}),
                    ("deploy_nominal", d, None, DEPLOY_NOMINAL),
                    ("deploy_trained", d, None, trained), ("robust", d, None, {})):
                v = Variant(policy, over)
                specs = build_specs(path, [v], opts.seeds, common=common, quick=opts.quick,
                                    text=text, deploy_file=d, deploy_runs=RUNS)
                lines.append(Line(str(path), v, specs, label=policy))
        return lines

    def report(self, lines, by_key, out, opts):
        files, _ = self.common_tables(lines, by_key, out)
        rows, targets, figs = [], [], []
        for g, (paper, deploy, margin, cost_target, _) in enumerate(SCENARIOS):
            group = lines[len(POLICIES) * g:len(POLICIES) * (g + 1)]
            recs = {ln.variant.name: ln.records(by_key) for ln in group}
            scen = Path(deploy).stem
            conds = list(recs["robust"][0]["deployment"])
            mine = {}
            for cond in conds:
                for policy in POLICIES:
                    r = condition_row(scen, cond, policy, recs[policy])
                    rows.append(r)
                    mine[(cond, policy)] = r
            targets.append(target_row(scen, mine, cost_target))
            figs.append(figures.save(rho_figure(scen, conds, recs),
                                     out / "figures" / f"rho_{scen}.png"))
        files += write_table(out / "tables", "robustness", rows, ROW_COLUMNS)
        files += write_table(out / "tables", "robustness_targets", targets, TARGET_COLUMNS)
        figs += _curves(lines, by_key, out)
        return {"tables": files, "figures": figs,
                "markdown": rows_markdown(rows) + "\n\n" + targets_markdown(targets)}


def _median(recs, cond, key, sub=None):
    v = [r["deployment"][cond][key] if sub is None else r["deployment"][cond][key][sub]
         for r in recs]
    v = [x for x in v if x is not None]
    return float(np.median(v)) if v else None


def condition_row(scenario: str, cond: str, policy: str, recs: list[dict]) -> dict:
    """Medians over the seeds of one policy's statistics under one condition."""
    shares = [r["deployment"][cond]["share_rho_min"] for r in recs]
    shares = [s for s in shares if s is not None]
    worst = Counter(r["deployment"][cond]["worst_subtask"] for r in recs
                    if r["deployment"][cond]["worst_subtask"] is not None)
    return {"scenario": scenario, "condition": cond, "policy": policy,
            "seeds": ",".join(str(r["seed"]) for r in recs),
            "runs_per_seed": recs[0]["deployment"][cond]["runs"],
            "rho_min": recs[0]["rho_min"] if policy != "margin" else None,
            "share_rho_min_median": float(np.median(shares)) if shares else None,
            "share_rho_min_min": min(shares) if shares else None,
            "share_rho_min_max": max(shares) if shares else None,
            "share_satisfied_median": _median(recs, cond, "share_satisfied"),
            **{f"{q}_median": _median(recs, cond, "rho_quantiles", q)
               for q in ("q05", "q50", "q95")},
            "cost_mean_median": _median(recs, cond, "cost_mean"),
            "cost_std_median": _median(recs, cond, "cost_std"),
            "train_cost_median": float(np.median([r["final"]["cost"] for r in recs])),
            "infeasible_total": int(sum(r["deployment"][cond]["infeasible_at_start"]
                                        for r in recs)),
            "worst_subtask": worst.most_common(1)[0][0] if worst else None}


def target_row(scenario: str, rows: dict, cost_target) -> dict:
    """The issue's target under ``deployment`` against the robust policy's medians."""
    nom, mar, dn, dt, rob = (rows[("deployment", p)] for p in POLICIES)
    kind, value = cost_target
    bound = value * nom["cost_mean_median"] if kind == "ratio" else value
    share = rob["share_rho_min_median"]
    return {"scenario": scenario, "share_target": SHARE_TARGET, "share_rho_min_median": share,
            "share_met": share is not None and share >= SHARE_TARGET,
            "cost_target": (f"<= {value} x nominal's mean C ({bound:.4g})" if kind == "ratio"
                            else f"<= {value} s"),
            "cost_mean_median": rob["cost_mean_median"],
            "nominal_cost_mean_median": nom["cost_mean_median"],
            "nominal_train_cost_median": nom["train_cost_median"],
            "cost_met": rob["cost_mean_median"] is not None and rob["cost_mean_median"] <= bound,
            "margin_share_rho_min_median": mar["share_rho_min_median"],
            "margin_cost_mean_median": mar["cost_mean_median"],
            "nominal_share_rho_min_median": nom["share_rho_min_median"],
            "deploy_nominal_share_rho_min_median": dn["share_rho_min_median"],
            "deploy_nominal_cost_mean_median": dn["cost_mean_median"],
            "deploy_trained_share_rho_min_median": dt["share_rho_min_median"],
            "deploy_trained_cost_mean_median": dt["cost_mean_median"]}


def _pct(v):
    return "—" if v is None else f"{100 * v:.1f} %"


def _num(v, f=".4f"):
    return "—" if v is None else format(v, f)


def rows_markdown(rows) -> str:
    return markdown(rows, [
        ("scenario", "scenario"), ("condition", "condition"), ("policy", "policy"),
        ("share ρ ≥ ρ_min: median [min, max]", lambda r: f"{_pct(r['share_rho_min_median'])} "
         f"[{_pct(r['share_rho_min_min'])}, {_pct(r['share_rho_min_max'])}]"),
        ("share ρ ≥ 0", lambda r: _pct(r["share_satisfied_median"])),
        ("ρ q05 / q50 / q95", lambda r: f"{_num(r['q05_median'])} / {_num(r['q50_median'])} / "
         f"{_num(r['q95_median'])}"),
        ("mean C", lambda r: _num(r["cost_mean_median"], ".3f")),
        ("infeasible at start", "infeasible_total"), ("worst subtask", "worst_subtask")])


def targets_markdown(rows) -> str:
    return markdown(rows, [
        ("scenario", "scenario"),
        ("robust: share ≥ ρ_min (target ≥ 95 %)", lambda r: _pct(r["share_rho_min_median"])
         + (" met" if r["share_met"] else " NOT met")),
        ("robust: mean C", lambda r: _num(r["cost_mean_median"], ".3f")),
        ("cost target", lambda r: r["cost_target"] + (" met" if r["cost_met"] else " NOT met")),
        ("nominal: share, mean C (training C)",
         lambda r: f"{_pct(r['nominal_share_rho_min_median'])}, "
                   f"{_num(r['nominal_cost_mean_median'], '.3f')} "
                   f"({_num(r['nominal_train_cost_median'], '.3f')})"),
        ("margin: share, mean C", lambda r: f"{_pct(r['margin_share_rho_min_median'])}, "
                                            f"{_num(r['margin_cost_mean_median'], '.3f')}"),
        ("deploy_nominal: share, mean C",
         lambda r: f"{_pct(r['deploy_nominal_share_rho_min_median'])}, "
                   f"{_num(r['deploy_nominal_cost_mean_median'], '.3f')}"),
        ("deploy_trained: share, mean C",
         lambda r: f"{_pct(r['deploy_trained_share_rho_min_median'])}, "
                   f"{_num(r['deploy_trained_cost_mean_median'], '.3f')}")])


def rho_figure(scenario: str, conds: list[str], recs: dict):
    """Histograms of ``rho`` of all runs of all seeds, one panel per condition, per policy."""
    fig = _new_figure((3.2 * len(conds), 3.0))
    axes = fig.subplots(1, len(conds), squeeze=False)[0]
    rho_min = recs["nominal"][0]["rho_min"]
    for ax, cond in zip(axes, conds):
        pooled = {p: np.concatenate([np.asarray(r["deployment"][cond]["robustness"])
                                     for r in recs[p]]) for p in POLICIES}
        lo = min(np.quantile(v, 0.005) for v in pooled.values())
        hi = max(np.quantile(v, 0.995) for v in pooled.values())
        bins = np.linspace(min(lo, rho_min), max(hi, rho_min), 60)
        for p in POLICIES:
            v = np.clip(pooled[p], bins[0], bins[-1])
            share = np.mean(pooled[p] >= rho_min)
            # robust shares its runs with one of the others: dashed, so both stay visible
            ax.hist(v, bins=bins, histtype="step", color=COLORS[p], density=True,
                    ls="--" if p == "robust" else "-", label=f"{p} ({100 * share:.0f} % ≥ ρ_min)")
        ax.axvline(rho_min, color="k", lw=0.8, ls="--")
        ax.set_title(cond.replace("_", " "), fontsize=9)
        ax.set_xlabel("ρ")
        ax.legend(fontsize=6, loc="upper left")
    axes[0].set_ylabel(f"{scenario}: density")
    return fig


def _curves(lines, by_key, out: Path) -> list[Path]:
    paths = []
    k = len(POLICIES)
    for g in range(len(lines) // k):
        group = lines[k * g:k * (g + 1)]
        panel = [(Path(group[-1].scenario_file).stem,
                  [(ln.label, ln.records(by_key), COLORS[ln.variant.name], "-") for ln in group])]
        rho_min = group[0].records(by_key)[0]["rho_min"]
        fig = figures.plot_curve_panels(panel, rho_min)
        paths.append(figures.save(fig, out / "figures" / f"curves_{group[-1].scenario}.png"))
    return paths

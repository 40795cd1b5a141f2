"""What every experiment is made of: ``Line`` (a scenario and variant over the seeds),
``Options`` (what the command line gives) and the ``Experiment`` base class (``plan`` and
``report``); the experiments themselves are in ``catalog`` and ``robustness``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..scenario.files import config_dir  # noqa: F401 (the one resolver; re-exported)
from .spec import RunSpec, Variant, build_specs
from .tables import CURVE_COLUMNS, SUMMARY_COLUMNS, curve_rows, summary_row, write_table


@dataclass
class Line:
    """One scenario and variant over the seeds: what a curve, a table row is made of."""

    scenario_file: str
    variant: Variant
    specs: list[RunSpec]
    label: str = ""

    @property
    def scenario(self) -> str:
        return self.specs[0].scenario_name

    def records(self, by_key: dict) -> list[dict]:
        return [by_key[s.key] for s in self.specs]


@dataclass
class Options:
    """What the command line gives an experiment."""

    seeds: list[int]
    quick: bool = False
    common: dict = field(default_factory=dict)       # --set, for every run
    scenarios: list[str] = field(default_factory=list)
    variants: list[Variant] = field(default_factory=list)
    cost_target: float | None = None
    eval_runs: int = 0                                # compare: noisy runs of each learned policy


class Experiment:
    name = ""
    help = ""
    default_seeds = "0-9"
    takes_scenarios = False

    def plan(self, opts: Options) -> list[Line]:
        raise NotImplementedError

    def report(self, lines: list[Line], by_key: dict, out: Path, opts: Options) -> dict:
        raise NotImplementedError

    # ----- what every experiment writes -------------------------------------------------------
    @staticmethod
    def lines_of(scenario_file, variants, opts: Options, *, eval_runs=0, labels=None) -> list[Line]:
        specs = build_specs(scenario_file, variants, opts.seeds, common=opts.common,
                            eval_runs=eval_runs, quick=opts.quick)
        n = len(opts.seeds)
        return [Line(str(scenario_file), v, specs[i * n:(i + 1) * n],
                     (labels or {}).get(v.name, v.name)) for i, v in enumerate(variants)]

    @staticmethod
    def common_tables(lines, by_key, out: Path, cost_target=None) -> tuple[list, list[dict]]:
        rows = [summary_row(ln.scenario, ln.variant.name, ln.records(by_key), cost_target)
                for ln in lines]
        crow = [r for ln in lines for r in curve_rows(ln.scenario, ln.variant.name,
                                                      ln.records(by_key))]
        files = write_table(out / "tables", "summary", rows, SUMMARY_COLUMNS)
        files += write_table(out / "tables", "curves", crow, CURVE_COLUMNS)
        return files, rows

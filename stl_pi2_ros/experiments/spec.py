"""What a sweep runs: seed ranges, variants, and one ``RunSpec`` per (scenario, variant, seed).

A **variant** is a name plus ``--set``-style overrides: any key that ``stl-pi2 train --set``
accepts (the PI^2 settings, and whatever later settings the trainer learns), and ``base_law``
(``ppc``, ``lin`` or ``none``). Overrides reach ``runner.Trainer(scenario, base_law=...,
seed=..., **overrides)`` unchanged, exactly as ``train --set`` passes them, so a setting is
valid in a variant precisely when it is valid for ``train --set``.

Syntax (``docs/results.md``, *Variants*)::

    --variant NAME:KEY=VALUE,KEY=VALUE     overrides; values are YAML (true, 2e-5, [1, 2])
    --variant NAME:                        the scenario as written, called NAME
    --variant NAME                         a preset: default, ppc, lin, none
    --variants FILE                        YAML or JSON mapping NAME -> {KEY: VALUE, ...}

The **run key** names a result file: ``<scenario>-<law>-s<seed>-<hash>``, where the hash
(12 hex digits of SHA-256) covers the scenario's content (the parsed YAML, so comments and
layout do not count), the base law, the overrides that differ from the scenario's own values,
the seed and the evaluation; a changed scenario or override gets a new key, and two variants
that configure the same run (``default`` and ``ppc`` on a PPC scenario) share one file.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..core.options import Option
from ..errors import ConfigError
from ..scenario import yaml12

#: Variants usable by name alone.
PRESETS = {"default": {}, "ppc": {"base_law": "ppc"}, "lin": {"base_law": "lin"},
           "none": {"base_law": "none"}}

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+=-]*$")


def parse_seeds(text: str) -> list[int]:
    """``'0-9'``, ``'3'``, ``'0,2,5'`` or ``'0-4,10-12'`` to a sorted list of distinct seeds."""
    seeds: set[int] = set()
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise ConfigError(f"--seeds {text!r}: expected seeds like 0-9, 3 or 0,2,5")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise ConfigError(f"--seeds {text!r}: the range {lo}-{hi} is empty; write {hi}-{lo}")
        seeds.update(range(lo, hi + 1))
    return sorted(seeds)


def parse_jobs(text) -> int | None:
    """``--jobs``: a number of parallel runs >= 1; None (all cores) when not given."""
    if text is None:
        return None
    try:
        jobs = int(text)
    except (TypeError, ValueError):
        raise ConfigError(f"--jobs {text!r}: expected a number of parallel runs >= 1") from None
    if jobs < 1:
        raise ConfigError(f"--jobs {text!r}: expected a number of parallel runs >= 1")
    return jobs


def parse_assignments(text: str, where: str) -> dict:
    """``'a=1,b=[1, 2],c=true'`` to ``{'a': 1, 'b': [1, 2], 'c': True}`` (values are YAML)."""
    out: dict = {}
    for item in _split_top_level(text):
        if not item.strip():
            continue
        if "=" not in item:
            raise ConfigError(f"{where}: {item.strip()!r} is not KEY=VALUE")
        key, value = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"{where}: {item.strip()!r} has no key")
        out[key] = parse_value(value, f"{where}: {key}")
    return out


def parse_value(text: str, where: str):
    """A YAML 1.2 value, read as ``train --set`` reads it (``yaml12.load_value``)."""
    return yaml12.load_value(text, where)


def _split_top_level(text: str) -> list[str]:
    """Split at commas outside brackets, so that ``a=[1, 2],b=3`` gives two items."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += ch in "[{"
        depth -= ch in "]}"
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    return parts


@dataclass(frozen=True)
class Variant:
    """A named set of overrides (``base_law`` among them, if given)."""

    name: str
    overrides: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ConfigError(f"variant name {self.name!r}: expected letters, digits and "
                              f"_ . + = - (it names files)")
        if not isinstance(self.overrides, dict) or not all(isinstance(k, str)
                                                           for k in self.overrides):
            raise ConfigError(f"variant {self.name!r}: overrides {self.overrides!r}: expected a "
                              f"mapping of setting names to values")

    @property
    def base_law(self):
        return self.overrides.get("base_law")

    @property
    def settings(self) -> dict:
        """The overrides other than ``base_law``: what ``Trainer`` receives as keywords."""
        return {k: v for k, v in self.overrides.items() if k != "base_law"}


def parse_variant(text: str) -> Variant:
    """One ``--variant`` argument (see the module docstring)."""
    if ":" not in text:
        name = text.strip()
        if name not in PRESETS:
            raise ConfigError(f"--variant {text!r}: unknown variant {name!r}; presets are "
                              f"{sorted(PRESETS)}, or write NAME:KEY=VALUE,...")
        return Variant(name, dict(PRESETS[name]))
    name, rest = text.split(":", 1)
    name = name.strip()
    return Variant(name, parse_assignments(rest, f"--variant {name!r}"))


def load_variants_file(path) -> list[Variant]:
    """A YAML or JSON file mapping variant names to overrides (``{}`` or null: as written)."""
    path = Path(path)
    data = yaml12.load(path.read_text(encoding="utf-8"), f"--variants {path}")  # JSON is YAML
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"--variants {path}: expected a mapping of variant names to settings, "
                          f"e.g. 'lin: {{base_law: lin}}'")
    out = []
    for name, overrides in data.items():
        overrides = {} if overrides is None else overrides
        if not isinstance(overrides, dict):
            raise ConfigError(f"--variants {path}: variant {name!r} = {overrides!r}: expected "
                              f"a mapping of settings")
        out.append(Variant(str(name), dict(overrides)))
    return out


def unique_variants(variants: list[Variant]) -> list[Variant]:
    """Refuse two variants of the same name."""
    seen = set()
    for v in variants:
        if v.name in seen:
            raise ConfigError(f"variant {v.name!r} is given twice")
        seen.add(v.name)
    return variants


def canonical_scenario(text: str, path) -> dict:
    """The parsed scenario mapping (what the hash covers)."""
    return yaml12.load(text, str(path))


@dataclass(frozen=True)
class RunSpec:
    """One training run: everything a worker needs, without shared files.

    Attributes
    ----------
    scenario_file : str
        Where the scenario came from (for the record).
    scenario_text : str
        The YAML the worker builds the scenario from.
    variant : str
    base_law : str
        Resolved: ``ppc``, ``lin`` or ``none``.
    settings : dict
        Keyword overrides of ``Trainer`` (PI^2 settings and later ones).
    seed : int
    eval_runs : int
        Noisy runs of the learned policy after training (0: none).
    key : str
        File name stem in ``DIR/runs/``.
    """

    scenario_file: str
    scenario_name: str
    scenario_text: str
    variant: str
    base_law: str
    settings: dict
    seed: int
    eval_runs: int
    key: str
    #: the scenario (YAML text) whose ``deployment:`` section and ``rho_min`` judge the learned
    #: policy, and how many runs per condition (0: no deployment evaluation; ``robustness``)
    deploy_text: str = ""
    deploy_runs: int = 0


def run_key(scenario_name: str, scenario_dict: dict, base_law: str, settings: dict, seed: int,
            eval_runs: int, deploy: dict | None = None) -> str:
    """``<scenario>-<law>-s<seed>-<sha256[:12]>`` (see the module docstring).

    ``deploy`` (the deployment evaluation: its scenario mapping and runs) is hashed only when
    given, so the keys of runs without one stay what they were.
    """
    payload = {"scenario": scenario_dict, "base_law": base_law, "settings": settings,
               "seed": int(seed), "eval_runs": int(eval_runs)}
    if deploy is not None:
        payload["deploy"] = deploy
    payload = json.dumps(payload, sort_keys=True, default=str)
    digest = hashlib.sha256(payload.encode()).hexdigest()[:12]
    return f"{scenario_name}-{base_law}-s{seed}-{digest}"


def _same(own, value) -> bool:
    """Whether an override repeats the scenario's own value: equal and of the same type
    (``1`` is not ``1.0`` nor ``True``); an option (``core.options``) equals its string.
    """
    if isinstance(own, Option):
        return isinstance(value, str) and own == value
    return own == value and type(own) is type(value)


#: ``--quick``: a few iterations of a few samples, a few evaluation runs.
QUICK_ITERATIONS, QUICK_SAMPLES_DIVISOR, QUICK_MIN_SAMPLES, QUICK_EVAL_RUNS = 3, 10, 4, 5


#: ``--quick``: deployment runs per condition.
QUICK_DEPLOY_RUNS = 50


def build_specs(scenario_file, variants: list[Variant], seeds: list[int], *,
                common: dict | None = None, eval_runs: int = 0,
                quick: bool = False, text: str | None = None, deploy_file=None,
                deploy_runs: int = 0) -> list[RunSpec]:
    """One ``RunSpec`` per variant and seed of one scenario file, every variant validated.

    ``common`` overrides apply to every variant (a variant's own value wins). A variant whose
    overrides ``Trainer`` refuses raises ``ConfigError`` naming the variant, before any run.
    ``text``: the scenario's YAML instead of the file's (a scenario derived from it).
    ``deploy_file`` and ``deploy_runs``: judge each learned policy under that scenario's
    ``deployment:`` conditions, ``deploy_runs`` runs per condition (``sweep.deployment_runs``).
    """
    from ..training.runner import Trainer
    from ..scenario.loader import Scenario

    path = Path(scenario_file)
    text = path.read_text() if text is None else text
    deploy_text, deploy = "", None
    if deploy_runs:
        deploy_text = Path(deploy_file).read_text()
        deploy_dict = canonical_scenario(deploy_text, deploy_file)
        try:
            dep = Scenario.from_dict(deploy_dict, source=str(deploy_file))
        except ConfigError as e:
            raise ConfigError(f"{deploy_file}: {e}") from None
        if dep.deployment is None:
            raise ConfigError(f"{deploy_file}: no deployment: section to judge the policies by")
        deploy_runs = min(deploy_runs, QUICK_DEPLOY_RUNS) if quick else int(deploy_runs)
        # what judges: the conditions, rho_min, the cost and the task (not the deployment
        # file's own training settings, which only its own runs use)
        deploy = {"deployment": dep.deployment.as_dict(), "rho_min": dep.rho_min,
                  "cost": deploy_dict.get("cost"), "stl": dep.stl, "runs": deploy_runs}
    scenario_dict = canonical_scenario(text, path)
    try:
        scenario = Scenario.from_dict(scenario_dict, source=str(path))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    own = dict(vars(scenario.pi2))
    if deploy is not None and dep.stl != scenario.stl:
        raise ConfigError(f"{deploy_file}: its task is not that of {path}; a deployment "
                          f"scenario judges policies of the same task")
    specs = []
    for v in variants:
        overrides = {**(common or {}), **v.overrides}
        law = overrides.pop("base_law", None)
        if law is not None and law not in ("ppc", "lin", "none"):
            raise ConfigError(f"variant {v.name!r}: base_law = {law!r}: expected 'ppc', 'lin' "
                              f"or 'none'")
        try:
            trainer = Trainer(scenario, base_law=law, seed=0, **overrides)
        except (ConfigError, TypeError) as e:
            raise ConfigError(f"variant {v.name!r}: {e}") from None
        if quick:
            overrides["iterations"] = min(trainer.config.iterations, QUICK_ITERATIONS)
            overrides["samples"] = max(QUICK_MIN_SAMPLES,
                                       trainer.config.samples // QUICK_SAMPLES_DIVISOR)
        # a value equal to the scenario's own does not make another run
        settings = {k: val for k, val in sorted(overrides.items())
                    if not (k in own and _same(own[k], val))}
        runs = min(eval_runs, QUICK_EVAL_RUNS) if quick else eval_runs
        for seed in seeds:
            key = run_key(scenario.name, scenario_dict, trainer.law.kind, settings, seed, runs,
                          deploy)
            specs.append(RunSpec(scenario_file=str(path), scenario_name=scenario.name,
                                 scenario_text=text, variant=v.name, base_law=trainer.law.kind,
                                 settings=settings, seed=int(seed), eval_runs=runs, key=key,
                                 deploy_text=deploy_text, deploy_runs=deploy_runs))
    return specs

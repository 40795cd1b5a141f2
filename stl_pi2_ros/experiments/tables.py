"""Statistics over seeds, and tables written as CSV plus the same rows as JSON.

Symbols
-------
==============  =====================  =====================================================
paper           code                   meaning
==============  =====================  =====================================================
``C^(k)_s``     ``cost[s, k]``         cost of seed ``s``'s mean policy after iteration ``k``
``rho^(k)_s``   ``rho[s, k]``          its robustness
``rho_min``     ``rho_min``            required robustness
==============  =====================  =====================================================

"Iterations until" a target is met by the **mean over seeds**: the first iteration ``k`` from
which the mean curve stays at the target to the end (``mean_s C^(k')_s <= C*`` for every
``k' >= k``), so that a curve touching the target once and leaving it again does not count;
``None`` if it is not met at the last iteration.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np


def iterations_until(curve, target: float, *, above: bool = False) -> int | None:
    """First index from which ``curve <= target`` (``>=`` with ``above``) holds to the end.

    >>> iterations_until([5.0, 4.0, 5.0, 4.4, 4.5], 4.5)
    3
    >>> iterations_until([0.0, 0.06, 0.04], 0.05, above=True) is None
    True
    """
    c = np.asarray(curve, dtype=float)
    ok = c >= target if above else c <= target      # NaN is never ok
    bad = np.flatnonzero(~ok)
    if not bad.size:
        return 0
    first = int(bad[-1]) + 1
    return first if first < c.size else None


def curves(records: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """``cost (S, K+1)`` and ``rho (S, K+1)`` of the mean policy of each record's history."""
    C = np.array([[h["cost"] for h in r["history"]] for r in records], dtype=float)
    rho = np.array([[h["robustness"] for h in r["history"]] for r in records], dtype=float)
    return C, rho


def spread(values) -> dict:
    """mean, std (population), median, min and max of a 1-D sample."""
    v = np.asarray(values, dtype=float)
    return {"mean": float(np.mean(v)), "std": float(np.std(v)), "median": float(np.median(v)),
            "min": float(np.min(v)), "max": float(np.max(v))}


#: Columns of the summary row of one (scenario, variant) over its seeds.
SUMMARY_COLUMNS = [
    "scenario", "variant", "base_law", "seeds", "K", "N", "rollouts", "rho_min",
    "cost_mean", "cost_std", "cost_median", "cost_min", "cost_max",
    "rho_mean", "rho_std", "rho_median", "rho_min_seed", "rho_max_seed",
    "share_rho_min", "cost_target", "iters_to_cost_target", "iters_to_rho_min", "wall_s_mean"]


def summary_row(scenario: str, variant: str, records: list[dict],
                cost_target: float | None = None) -> dict:
    """One summary row over the seeds of a (scenario, variant) (see ``SUMMARY_COLUMNS``).

    ``rollouts`` is the training budget ``K N`` (the noise-free mean rollouts not counted);
    ``share_rho_min`` the share of seeds whose final policy has ``rho >= rho_min``.
    """
    rho_min = records[0]["rho_min"]
    C, rho = curves(records)
    fc, fr = spread(C[:, -1]), spread(rho[:, -1])
    K, N = records[0]["K"], records[0]["N"]
    return {
        "scenario": scenario, "variant": variant, "base_law": records[0]["base_law"],
        "seeds": seed_text([r["seed"] for r in records]), "K": K, "N": N, "rollouts": K * N,
        "rho_min": rho_min,
        "cost_mean": fc["mean"], "cost_std": fc["std"], "cost_median": fc["median"],
        "cost_min": fc["min"], "cost_max": fc["max"],
        "rho_mean": fr["mean"], "rho_std": fr["std"], "rho_median": fr["median"],
        "rho_min_seed": fr["min"], "rho_max_seed": fr["max"],
        "share_rho_min": float(np.mean(rho[:, -1] >= rho_min)),
        "cost_target": cost_target,
        "iters_to_cost_target": (None if cost_target is None
                                 else iterations_until(C.mean(0), cost_target)),
        "iters_to_rho_min": iterations_until(rho.mean(0), rho_min, above=True),
        "wall_s_mean": float(np.mean([r["wall_s"] for r in records])),
    }


def evaluation_seed_rows(records: list[dict]) -> list[dict]:
    """Per seed: the mean and std over its noisy evaluation runs of cost and robustness, the
    share of those runs with ``rho >= rho_min``, and the noise-free final cost and robustness.
    """
    out = []
    for r in records:
        ev = r["evaluation"]
        out.append({"base_law": r["base_law"], "seed": r["seed"], "runs": ev["runs"],
                    "cost_mean": ev["cost_mean"], "cost_std": ev["cost_std"],
                    "rho_mean": ev["robustness_mean"], "rho_std": ev["robustness_std"],
                    "satisfied_frac": ev["satisfied_frac"], "train_cost": r["final"]["cost"],
                    "train_rho": r["final"]["robustness"]})
    return out


def evaluation_row(scenario: str, variant: str, records: list[dict]) -> dict:
    """The noisy evaluation of a (scenario, variant) over its seeds.

    ``first_*``: the first seed's mean and std over its runs (the paper's one controller);
    ``<stat>_median|min|max``: over the seeds, of each seed's ``cost_mean``, ``cost_std``,
    ``rho_mean``, ``rho_std``; ``pooled_*``: over all runs of all seeds.
    """
    seeds = evaluation_seed_rows(records)
    first = seeds[0]
    row = {"scenario": scenario, "variant": variant, "base_law": records[0]["base_law"],
           "seeds": seed_text([r["seed"] for r in records]), "runs_per_seed": first["runs"],
           "first_seed": first["seed"],
           "first_cost_mean": first["cost_mean"], "first_cost_std": first["cost_std"],
           "first_rho_mean": first["rho_mean"], "first_rho_std": first["rho_std"]}
    for key in ("cost_mean", "cost_std", "rho_mean", "rho_std"):
        s = spread([p[key] for p in seeds])
        row.update({f"{key}_median": s["median"], f"{key}_min": s["min"], f"{key}_max": s["max"]})
    C = np.concatenate([r["evaluation"]["cost"] for r in records])
    rho = np.concatenate([r["evaluation"]["robustness"] for r in records])
    row.update(pooled_cost_mean=float(C.mean()), pooled_cost_std=float(C.std()),
               pooled_rho_mean=float(rho.mean()), pooled_rho_std=float(rho.std()),
               pooled_satisfied_frac=float(np.mean(rho >= records[0]["rho_min"])))
    return row


CURVE_COLUMNS = ["scenario", "variant", "iteration", "seeds", "cost_mean", "cost_std",
                 "rho_mean", "rho_std"]


def curve_rows(scenario: str, variant: str, records: list[dict]) -> list[dict]:
    """Mean and std over seeds of cost and robustness at every iteration."""
    C, rho = curves(records)
    return [{"scenario": scenario, "variant": variant, "iteration": k, "seeds": C.shape[0],
             "cost_mean": float(C[:, k].mean()), "cost_std": float(C[:, k].std()),
             "rho_mean": float(rho[:, k].mean()), "rho_std": float(rho[:, k].std())}
            for k in range(C.shape[1])]


def seed_text(seeds) -> str:
    """``[0, 1, 2, 5]`` -> ``'0-2,5'``."""
    seeds = sorted(seeds)
    parts, start = [], None
    for i, s in enumerate(seeds):
        if start is None:
            start = s
        if i + 1 == len(seeds) or seeds[i + 1] != s + 1:
            parts.append(f"{start}" if start == s else f"{start}-{s}")
            start = None
    return ",".join(parts)


def write_table(tables_dir, name: str, rows: list[dict], columns: list[str]) -> list[Path]:
    """``tables_dir/name.csv`` and ``tables_dir/name.json`` (a list of row objects)."""
    tables_dir = Path(tables_dir)
    tables_dir.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = tables_dir / f"{name}.csv", tables_dir / f"{name}.json"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="raise")
        w.writeheader()
        for r in rows:
            w.writerow({c: _csv_value(r.get(c)) for c in columns})
    json_path.write_text(json.dumps([{c: r.get(c) for c in columns} for r in rows], indent=1))
    return [csv_path, json_path]


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, float) and math.isfinite(v):
        return repr(round(v, 6))
    return v


def markdown(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """A Markdown table of ``rows`` with ``(header, format)`` columns; format is a callable
    of the row or a key.
    """
    head = "| " + " | ".join(h for h, _ in columns) + " |"
    sep = "| " + " | ".join("---" for _ in columns) + " |"
    body = ["| " + " | ".join(str(f(r) if callable(f) else r.get(f)) for _, f in columns) + " |"
            for r in rows]
    return "\n".join([head, sep] + body)


def pm(mean, std, digits: int = 3) -> str:
    """``'4.000 ± 0.000'``."""
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def never(v) -> str:
    return "never" if v is None else str(v)

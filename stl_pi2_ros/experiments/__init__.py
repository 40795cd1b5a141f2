"""``stl-pi2 experiment``: the paper's experiments, and any comparison, as one command each.

::

    stl-pi2 experiment NAME [SCENARIO ...] [--seeds 0-9] [--jobs J] [--out DIR] [--quick]
                            [--variant NAME:KEY=VALUE,...]... [--variants FILE]
                            [--set KEY=VALUE]... [--cost-target C] [--eval-runs R] [--quiet]

``NAME`` is ``convergence``, ``noise``, ``three-robots``, ``compare`` or ``robustness``
(``catalog``);
``SCENARIO`` files and ``--variant(s)`` are for ``compare`` (``spec``). The runs go through
``sweep.run_sweep`` (parallel, resumable); the tables and figures come from the records.

Output (``DIR``, default ``experiments/NAME``)::

    DIR/runs/<key>.json          one record per (scenario, variant, seed)
    DIR/tables/*.csv, *.json     the same rows in both
    DIR/figures/*.png
    DIR/experiment.json          command, seeds, jobs, machine, wall time, runs computed/reused
    DIR/invocations.jsonl        one line per call (a rerun does not hide the first call's time)

From Python: ``run_experiment("convergence", seeds=[0, 1], quick=True, out="tmp")``; inside
``joblib.parallel_config(backend="dask")`` the runs go to a Dask cluster.
"""

from .command import NAMES, add_parser

__all__ = ["NAMES", "EXPERIMENTS", "run_experiment", "add_parser"]


def __getattr__(name):
    """Load ``run_experiment`` and ``EXPERIMENTS`` on first use.

    They import numpy, matplotlib and joblib; registering the subcommand stays cheap.
    """
    if name in ("run_experiment", "EXPERIMENTS"):
        from . import driver
        return getattr(driver, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

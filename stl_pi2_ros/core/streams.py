"""The seeded random streams of a run, one ``SeedSequence`` spawn key per use.

Separate processes (the learner, each controller, each shard) build the same generator from
``(seed, key)``, so that they draw the same numbers as the one-process run:

=================  ================================  ==========================================
spawn key          function                          what it draws
=================  ================================  ==========================================
``(0,)``           ``sampler_rng(seed)``             the parameter samples of all columns
``(3, r)``         ``sampler_rng(seed, r)``          the parameter samples of robot ``r``
``(1, b, row)``    ``noise_rng(seed, b, row)``       process noise of row ``row`` of batch ``b``
                                                     (``train_under: deployment``: the
                                                     deployment's)
``(2,)``           ``evaluation_rng(seed)``          the noise of ``evaluate``'s runs
``(4, b, row)``    ``offset_rng(seed, b, row)``      start offsets of row ``row`` of batch ``b``
``(5,)``           ``evaluation_offset_rng(seed)``   the start offsets of ``evaluate``'s runs
``(6, j)``         ``fixed_noise_rng(seed, j)``      noise of the mean policy's draw ``j``, the
                                                     same in every iteration (``train_under``)
``(7, j)``         ``fixed_offset_rng(seed, j)``     start offsets of the mean's draw ``j``
=================  ================================  ==========================================

Replanning (``deploy.replan``): ``(8, run, c)``, ``replan_rng(seed, c, run=run)``, the samples
of cycle ``c`` of deployment run ``run`` (all columns); ``(9, run, c, r)``,
``replan_rng(seed, c, r, run)``, robot ``r``'s block of them. These are not numpy generators
but ``kernels.counter_normals.CounterNormals`` streams keyed by the spawn key's first 64-bit
word: a cycle has 50 ms, numpy's normals took a quarter of it (docs/decisions.md §24).
"""

from __future__ import annotations

import numpy as np

from ..kernels.counter_normals import CounterNormals


def sampler_rng(seed: int, robot: int | None = None) -> np.random.Generator:
    """Generator of the parameter samples: of all columns (``robot=None``) or of one robot's."""
    key = (0,) if robot is None else (3, int(robot))
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def noise_rng(seed: int, batch_index: int, row: int = 0) -> np.random.Generator:
    """Generator of the process noise of row ``row`` of batch ``batch_index`` of a run."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, batch_index, row)))


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key)))


def evaluation_rng(seed: int) -> np.random.Generator:
    """Generator of the noise of ``evaluate``'s runs."""
    return _rng(seed, 2)


def offset_rng(seed: int, batch_index: int, row: int) -> np.random.Generator:
    """Generator of the start offsets of row ``row`` of batch ``batch_index``."""
    return _rng(seed, 4, batch_index, row)


def evaluation_offset_rng(seed: int) -> np.random.Generator:
    """Generator of the start offsets of ``evaluate``'s runs."""
    return _rng(seed, 5)


def fixed_noise_rng(seed: int, draw: int) -> np.random.Generator:
    """Generator of the noise of the mean policy's draw ``draw`` (the same every iteration)."""
    return _rng(seed, 6, draw)


def fixed_offset_rng(seed: int, draw: int) -> np.random.Generator:
    """Generator of the start offsets of the mean policy's draw ``draw``."""
    return _rng(seed, 7, draw)


def replan_rng(seed: int, cycle: int, robot: int | None = None,
               run: int = 0) -> CounterNormals:
    """Normals of the parameter samples of replanning cycle ``cycle`` (``deploy.replan``).

    One stream per cycle (and per robot with separate covariance blocks), so a replanner that
    restarts, or a node that runs one cycle of a one-process evaluation, draws the same numbers.
    A ``CounterNormals`` (``standard_normal(out=...)`` as a numpy generator's), keyed by the
    first 64-bit word of ``SeedSequence(seed, spawn_key=key)``.
    """
    key = (8, run, cycle) if robot is None else (9, run, cycle, robot)
    ss = np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key))
    return CounterNormals(int(ss.generate_state(1, np.uint64)[0]))

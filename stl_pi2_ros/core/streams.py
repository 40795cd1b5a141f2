"""The seeded random streams of a run, one ``SeedSequence`` spawn key per use.

Separate processes (the learner, each controller, each shard) build the same generator from
``(seed, key)``, so that they draw the same numbers as the one-process run:

=================  ===========================  ===========================================
spawn key          function                     what it draws
=================  ===========================  ===========================================
``(0,)``           ``sampler_rng(seed)``        the parameter samples of all columns
``(3, r)``         ``sampler_rng(seed, r)``     the parameter samples of robot ``r``
``(1, b, row)``    ``noise_rng(seed, b, row)``  process noise of row ``row`` of batch ``b``
=================  ===========================  ===========================================
"""

from __future__ import annotations

import numpy as np


def sampler_rng(seed: int, robot: int | None = None) -> np.random.Generator:
    """Generator of the parameter samples: of all columns (``robot=None``) or of one robot's."""
    key = (0,) if robot is None else (3, int(robot))
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def noise_rng(seed: int, batch_index: int, row: int = 0) -> np.random.Generator:
    """Generator of the process noise of row ``row`` of batch ``batch_index`` of a run."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, batch_index, row)))

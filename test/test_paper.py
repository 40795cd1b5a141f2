"""The paper's reported numbers as slow regression checks: ``pytest -m slow``.

The figures beside the paper's are in docs/results.md (benchmarks/bench_fidelity.py).
"""

import numpy as np
import pytest

from stl_pi2_ros import evaluate, train

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("seed", range(5))
def test_three_robots_ppc_final(consensus, seed):
    """Paper: rho = 0.020, C = 8.01. Here: rho >= rho_min = 0.02 and C close to 8."""
    r = train(consensus, seed=seed)
    assert r.final["robustness"] >= 0.02
    assert r.final["cost"] <= 8.5


def test_three_robots_ppc_beats_lin_under_the_same_budget(consensus):
    ppc = train(consensus, seed=0)
    lin = train(consensus, seed=0, base_law="lin")
    assert lin.final["robustness"] < 0.02 <= ppc.final["robustness"]
    assert ppc.final["cost"] < lin.final["cost"]


@pytest.mark.parametrize("seed", range(3))
def test_simple_navigation(navigation, seed):
    """Paper: C = 4.50 s with rho = 0.046 (rho_min = 0.05)."""
    r = train(navigation, seed=seed)
    assert r.final["cost"] <= 4.5
    assert r.final["robustness"] >= 0.04


def test_noisy_navigation_ppc_spread(navigation_noisy):
    """Paper, 30 noisy runs: PPC C = 4.553 +/- 0.256, rho = 0.054 +/- 0.018.

    Over seeds 0-4 (one training is one noise draw: seed 0 alone ends with a wide spread,
    see docs/results.md), the median seed keeps the paper's tight robustness spread and PPC's
    spread stays below LIN's.
    """
    ppc, lin = [], []
    for seed in range(5):
        for law, out in (("ppc", ppc), ("lin", lin)):
            r = train(navigation_noisy, seed=seed, base_law=law)
            out.append(evaluate(navigation_noisy, r.theta, base_law=law, runs=30, seed=0))
    median = lambda key, evs: float(np.median([e[key] for e in evs]))  # noqa: E731
    assert max(e["cost_mean"] for e in ppc) <= 4.6
    assert 0.03 <= median("robustness_mean", ppc) <= 0.09
    assert median("robustness_std", ppc) <= 0.03
    assert median("robustness_std", ppc) < median("robustness_std", lin)

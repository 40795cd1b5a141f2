"""The operation count that bench_speed prints beside the rollout time, on hand-counted cases."""

import sys
from pathlib import Path

import numpy as np

from stl_pi2_ros import Scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import opcount  # noqa: E402


def scenario(psi, robots=1, coupling=0.0):
    return Scenario.from_dict({
        "name": "t", "dt": 0.01, "horizon": 1.0, "robots": [f"r{i + 1}" for i in range(robots)],
        "initial_state": [[0.0, 0.0]] * robots, "rho_min": 0.0, "cost": {"name": "energy"},
        "dynamics": {"coupling": coupling, "graph": "complete"},
        "task": [{"temporal": "F[0,1]", "psi": psi,
                  "funnel": {"rho_max": 1.0, "gamma_0": -2.0, "gamma_inf": 0.0, "t_c": 1.0},
                  "transform": {"beta": 0.5, "B": 2.0, "xi_c": 0.5}}]})


def test_one_robot_near_a_point():
    s = scenario([{"type": "point", "robot": 1, "op": "within", "center": [1.0, 0.0],
                   "radius": 0.5}])
    c = opcount.counts(s)
    # v: 4; |v| and h: 4; c s w dv into out: 6; xi, mix, S: 5; saturation: 7; Euler
    # without drift, x + dt u: 2 n = 4; running sum of theta: n = 2
    assert c["flops"] == 4 + 4 + 6 + 5 + 7 + 4 + 2
    assert (c["div"], c["sqrt"], c["expm1"], c["exp"], c["log"]) == (2 + 1 + 1, 1 + 1, 1, 0, 0)


def test_two_robots_a_conjunction_and_the_drift():
    s = scenario([{"type": "pair", "robots": [1, 2], "op": "at_least", "distance": 1.0},
                  {"type": "pair", "robots": [1, 2], "op": "at_most", "distance": 3.0}],
                 robots=2, coupling=0.1)
    c = opcount.counts(s)
    per_pred = 4 * 2 + 4 + 6 * 2
    smooth = 2 * 2 + 1
    # Euler with drift, n = 4: F x (2 n^2), + u (n), x + dt v (2 n)
    assert c["flops"] == 2 * per_pred + smooth + 5 + 2 * 7 + (2 * 16 + 4 + 8) + 4
    assert (c["div"], c["sqrt"], c["exp"], c["log"]) == (2 * 2 + 2 + 1 + 2, 2 + 2, 2, 1)


def test_expm1_share_counts_subtask_steps_past_xi_c():
    s = scenario([{"type": "point", "robot": 1, "op": "within", "center": [0.0, 0.0],
                   "radius": 0.5}])
    # rho = 0.5 - |p|: at p = 0, rho = 0.5 and xi = (1 - 0.5) / (1 - gamma) <= 1/6 < xi_c
    x = np.zeros((1, s.T + 1, s.n))
    assert opcount.expm1_share(s, x) == 0.0
    x[..., 0] = 3.0                                   # rho = -2.5: xi > 1 everywhere
    assert opcount.expm1_share(s, x) == 1.0

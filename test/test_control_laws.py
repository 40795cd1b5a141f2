"""Base laws: the PPC sign, the compiled law against the numpy reference, LIN, saturation."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import reference
from stl_pi2_ros import Scenario
from stl_pi2_ros.core.control_laws import LAW_LIN, LAW_NONE, LAW_PPC, BaseLaw
from stl_pi2_ros.errors import ConfigError


def one_subtask(psi, funnel, transform, robots=1, temporal="F[0,10]"):
    x0 = [[0.0, 0.0]] * robots
    return Scenario.from_dict({
        "name": "t", "dt": 0.01, "horizon": 10.0, "robots": [f"r{i + 1}" for i in range(robots)],
        "initial_state": x0, "rho_min": 0.0, "cost": {"name": "energy"},
        "input_bound": 100.0,
        "task": [{"temporal": temporal, "psi": psi, "funnel": funnel, "transform": transform}]})


GOAL = one_subtask([{"type": "point", "robot": 1, "op": "within", "center": [2.0, 1.0],
                     "radius": 0.5}],
                   {"rho_max": 0.5, "gamma_0": -6.0, "gamma_inf": 0.1, "t_c": 10.0},
                   {"beta": 0.8, "B": 3.0, "xi_c": 0.5})
AVOID = one_subtask([{"type": "point", "robot": 1, "op": "outside", "center": [0.0, 0.0],
                      "radius": 1.0}],
                    {"rho_max": 3.0, "gamma_0": -0.5, "gamma_inf": -0.5, "t_c": 10.0},
                    {"beta": 0.1, "B": 2.0, "xi_c": 0.8}, temporal="G[0,inf]")
PAIR = one_subtask([{"type": "pair", "robots": [1, 2], "op": "at_least", "distance": 1.0},
                    {"type": "pair", "robots": [1, 2], "op": "at_most", "distance": 3.0}],
                   {"rho_max": 1.0, "gamma_0": -2.0, "gamma_inf": -2.0, "t_c": 10.0},
                   {"beta": 0.3, "B": 2.0, "xi_c": 0.6}, robots=2, temporal="G[0,inf]")


@pytest.mark.parametrize("sc", [GOAL, AVOID, PAIR], ids=["goal", "avoid", "pair-conjunction"])
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_one_small_ppc_step_raises_rho_inside_the_funnel(sc, data):
    """docs/decisions.md §1: with u = +eps g^T drho/dx and f = 0, rho^psi rises if 0 < xi <= 1."""
    x = np.array(data.draw(st.lists(st.floats(-4, 4), min_size=sc.n, max_size=sc.n)))
    t = data.draw(st.integers(0, sc.T - 1))
    s = sc.subtasks[0]
    rho, grad = s.formula.psi.smooth(x)
    xi = float(s.funnel.xi(rho, t * sc.dt))
    degenerate = any(np.hypot(*p._v(x)) < 1e-3 for p in s.formula.psi.predicates)
    assume(1e-3 < xi <= 1.0 and np.linalg.norm(grad) > 1e-6 and not degenerate)
    u = sc.model.commands(x[None], t, np.zeros((1, sc.n)), LAW_PPC)[0]
    h = 1e-4
    rho_next, _ = s.formula.psi.smooth(x + h * u)
    assert rho_next > rho
    # and the opposite sign would lower it
    rho_wrong, _ = s.formula.psi.smooth(x - h * u)
    assert rho_wrong < rho


def test_ppc_points_to_the_goal():
    u = GOAL.model.commands(np.array([[0.0, 1.0]]), 0, np.zeros((1, 2)), LAW_PPC)[0]
    assert u[0] > 0 and abs(u[1]) < 1e-12


def test_compiled_law_matches_numpy_reference(consensus):
    rng = np.random.default_rng(3)
    x = consensus.x0 + rng.normal(scale=1.0, size=(40, consensus.n))
    for t in (0, 150, 500, 999):
        kff = rng.normal(scale=0.3, size=x.shape)
        u = consensus.model.commands(x, t, kff, LAW_PPC)
        ref = np.array([reference.saturate(reference.ppc_law(consensus, xb, t) + kb,
                                           consensus.input_bound) for xb, kb in zip(x, kff)])
        np.testing.assert_allclose(u, ref, rtol=0, atol=1e-12)


def test_per_robot_commands_are_bitwise_the_full_command(consensus):
    rng = np.random.default_rng(4)
    x = consensus.x0 + rng.normal(size=(17, consensus.n))
    kff = rng.normal(scale=0.5, size=x.shape)
    for law in (LAW_PPC, LAW_LIN, LAW_NONE):
        full = consensus.model.commands(x, 42, kff, law)
        parts = np.concatenate([consensus.model.commands(x, 42, kff, law, robots=(r, r + 1))
                                for r in range(consensus.R)], axis=1)
        np.testing.assert_array_equal(parts, full)


def test_lin_law_and_saturation(consensus):
    x = np.array([[0.1, -0.2, 0.3, 0.0, 0.2, 0.1]])
    u = consensus.model.commands(x, 0, np.zeros_like(x), LAW_LIN, gain=2.0)
    np.testing.assert_allclose(u, -2.0 * x, atol=1e-15)
    # saturation: projection onto ||u_i|| <= 1, direction kept
    kff = np.array([[3.0, 4.0, 0.3, 0.4, -6.0, 0.0]])
    u = consensus.model.commands(np.zeros((1, 6)), 0, kff, LAW_NONE)
    np.testing.assert_allclose(u, [[0.6, 0.8, 0.3, 0.4, -1.0, 0.0]], atol=1e-15)
    u = consensus.model.commands(consensus.x0[None] * 0 + 5, 3, kff * 10, LAW_PPC)
    assert np.all(np.hypot(u[:, 0::2], u[:, 1::2]) <= 1.0 + 1e-12)


def test_law_stays_finite_far_outside_the_funnel(consensus):
    x = np.full((3, consensus.n), 1e3)
    x[1] = -50.0
    x[2] = consensus.x0
    u = consensus.model.commands(x, 0, np.zeros_like(x), LAW_PPC)
    assert np.all(np.isfinite(u))


def test_base_law_validation():
    with pytest.raises(ConfigError, match="base_law.type"):
        BaseLaw(kind="pid")
    with pytest.raises(ConfigError, match="gain"):
        BaseLaw(kind="lin", gain=-1.0)

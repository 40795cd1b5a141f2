"""Cost-to-go: the suffix robustness against brute force over suffixes, the costs' remainders."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.core.costs import energy, time_to_reach
from stl_pi2_ros.core.costtogo import (cost_to_go, energy_to_go, fg_suffix_robustness,
                                       step_objective,
                                       subtask_suffix_robustness, suffix_robustness,
                                       suffix_robustness_reference, time_to_reach_to_go)
from stl_pi2_ros.core.pi2 import penalty
from stl_pi2_ros.core.stl import Conjunction, Predicate, Task, Temporal


@st.composite
def fg_case(draw):
    """A trace and an ``F[lo,hi] G[c,e]`` window (``e`` may be inf), in sample indices."""
    T = draw(st.integers(0, 14))
    r = np.array(draw(st.lists(st.integers(-20, 20).map(lambda k: k / 4), min_size=T + 1,
                               max_size=T + 1)))
    lo = draw(st.integers(0, T))
    hi = draw(st.integers(lo, T))
    c = draw(st.integers(0, T - lo))
    e = draw(st.one_of(st.just(math.inf), st.integers(c, c + T + 2).map(float)))
    return r, lo, hi, c, e


@settings(max_examples=200, deadline=None)
@given(fg_case())
def test_fg_suffix_robustness_equals_the_brute_force_over_suffixes(case):
    r, lo, hi, c, e = case
    np.testing.assert_array_equal(fg_suffix_robustness(r, lo, hi, c, e),
                                  suffix_robustness_reference(r, lo, hi, c, e))


def test_suffix_robustness_by_hand():
    r = np.array([0.0, 3.0, 1.0, 2.0, -1.0, 4.0])               # T = 5
    inf = math.inf
    # G[1,3]: min over [max(1, t), 3]; nothing left after 3
    np.testing.assert_array_equal(fg_suffix_robustness(r, 0, 0, 1, 3.0),
                                  [1.0, 1.0, 1.0, 2.0, inf, inf])
    # F[1,4]: max over [max(1, t), 4]
    np.testing.assert_array_equal(fg_suffix_robustness(r, 1, 4, 0, 0.0),
                                  [3.0, 3.0, 2.0, 2.0, -1.0, inf])
    # F[0,2] G[0,inf]: min over [max(2, t), 5]; the always-part never expires
    np.testing.assert_array_equal(fg_suffix_robustness(r, 0, 2, 0, inf),
                                  [-1.0, -1.0, -1.0, -1.0, -1.0, 4.0])
    # F[0,3] G[0,1]: at t = 0 the windows [t1, t1 + 1] give 0, 1, 1, -1: best 1. At t = 1 the
    # window of t1 = 0 keeps only its part ahead, [1, 1] -> 3 (the past is neutral): best 3. At
    # t = 3: t1 = 2 -> [3, 3] = 2, t1 = 3 -> min(2, -1): best 2. At t = 4: t1 = 3 -> [4, 4] = -1
    np.testing.assert_array_equal(fg_suffix_robustness(r, 0, 3, 0, 1.0),
                                  [1.0, 3.0, 1.0, 2.0, -1.0, inf])


def _task(dt, T):
    p = Predicate.near_point(0, (0.0, 0.0), 1.0, 1)
    psi = Conjunction((p,))
    specs = ["G[0.1,0.4]", "F[0.2,0.5]", "F[0,0.3] G[0.1,0.2]", "F[0.1,0.3] G[0,inf]", "G[0,inf]"]
    return Task(tuple(Temporal.parse(s, psi) for s in specs), dt, T, 1)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=11, max_size=11))
def test_task_suffix_robustness_at_t0_is_the_trajectory_robustness(values):
    task = _task(0.1, 10)
    rho_psi = np.repeat(np.array(values)[:, None], task.M, axis=1)     # (T+1, M)
    sub = subtask_suffix_robustness(task, rho_psi)
    np.testing.assert_array_equal(sub[0], task.subtask_robustness(rho_psi=rho_psi))
    # and each subtask column is the brute force of its F G form
    forms = [(0, 0, 1, 4.0), (2, 5, 0, 0.0), (0, 3, 1, 2.0), (1, 3, 0, math.inf),
             (0, 0, 0, 10.0)]
    for i, form in enumerate(forms):
        np.testing.assert_array_equal(sub[:, i],
                                      suffix_robustness_reference(rho_psi[:, i], *form))
    np.testing.assert_array_equal(suffix_robustness(task, rho_psi), sub.min(axis=-1))


@pytest.mark.parametrize("name", ["consensus", "navigation"])
def test_suffix_robustness_at_t0_on_the_scenarios(name, request):
    s = request.getfixturevalue(name)
    rng = np.random.default_rng(0)
    x, u = s.rollout(rng.normal(0, 0.02, (3, s.T, s.m)))
    rho_psi = s.task.psi_robustness(x)
    np.testing.assert_array_equal(suffix_robustness(s.task, rho_psi)[:, 0],
                                  s.task.robustness(rho_psi=rho_psi))


def test_energy_to_go_is_the_remaining_energy():
    rng = np.random.default_rng(1)
    u = rng.normal(size=(2, 6, 4))
    x = np.zeros((2, 7, 4))
    got = energy_to_go(x, u, rho_psi=None, dt=0.1, rho_min=0.0)
    ref = np.array([[0.1 * sum(float(u[b, s] @ u[b, s]) for s in range(t, 6)) for t in range(6)]
                    for b in range(2)])
    np.testing.assert_allclose(got, ref, rtol=1e-13)
    np.testing.assert_allclose(got[:, 0], energy(x, u, rho_psi=None, dt=0.1, rho_min=0.0),
                               rtol=1e-13)


def test_time_to_reach_to_go_sums_the_running_costs_still_to_come():
    r = np.array([[-1.0, -0.5, 0.02, 0.1, 0.06], [-1.0, -0.9, -0.8, -0.85, -0.9]])   # T = 4
    rho_psi = r[..., None]
    x, u = np.zeros((2, 5, 2)), np.zeros((2, 4, 2))
    dt, rho_min = 0.5, 0.05
    got = time_to_reach_to_go(x, u, rho_psi=rho_psi, dt=dt, rho_min=rho_min)
    C = time_to_reach(x, u, rho_psi=rho_psi, dt=dt, rho_min=rho_min)
    for b in range(2):
        s_star = round(C[b] / dt)                     # first reaching sample
        ref = [sum(dt for s in range(t, 5) if s < s_star) for t in range(4)]
        np.testing.assert_allclose(got[b], ref, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(got[:, 0], C)
    assert C.tolist() == [1.5, 1.0]                   # reached at 3 (0.1 >= 0.05); max -0.8 at 2


@pytest.mark.parametrize("name", ["consensus", "navigation"])
def test_step_objective_at_t0_is_the_trajectory_objective(name, request):
    s = request.getfixturevalue(name)
    rng = np.random.default_rng(2)
    x, u = s.rollout(rng.normal(0, 0.02, (4, s.T, s.m)))
    J = step_objective(s, x, u, lam=50.0)
    assert J.shape == (4, s.T)
    rho = s.task.robustness(x)
    np.testing.assert_allclose(J[:, 0], s.cost(x, u) + penalty(rho, s.rho_min, 50.0), rtol=1e-12)
    np.testing.assert_allclose(cost_to_go(s, x, u)[:, 0], s.cost(x, u), rtol=1e-12)
    assert np.all(np.diff(cost_to_go(s, x, u), axis=-1) <= 1e-15)     # costs still to come fall

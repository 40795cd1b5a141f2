"""Online replanning (``deploy.replan``, ``deploy.planbook``, ``deploy.closed_loop``) without ROS.

The checks of the issue: without noise, latency or offsets replanning from the learned plan
keeps rho >= the training's rho - 1e-3; the past-plus-future robustness equals
``Task.robustness`` of the concatenated trace; plan switching at step boundaries, late plans and
a stopped replanner against an injected clock. Besides: the continued rollout, the latency-aware
prediction coming true, reproducibility, the per-robot blocks and the settings' errors.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.core.conditions import Conditions
from stl_pi2_ros.deploy.closed_loop import closed_loop, evaluate_replan
from stl_pi2_ros.deploy.controller import CommandSettings, ControllerCore
from stl_pi2_ros.deploy.planbook import PlanBook
from stl_pi2_ros.deploy.replan import Plan, ReplanSettings, Replanner, better
from stl_pi2_ros.deploy.run import load_run
from stl_pi2_ros.deploy.timing import StepClock, seconds_to_ns
from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.training.deployment import evaluate

#: a short cycle, enough for the checks
FAST = dict(replan_iterations=2, replan_samples=8, replan_initial_iterations=2)


# ----- the continued rollout ------------------------------------------------------------------
@pytest.mark.parametrize("d", [0, 1, 5])
def test_from_step_continues_the_rollout_to_the_bit(consensus, d):
    m = consensus.model
    rng = np.random.default_rng(0)
    kff = np.cumsum(rng.normal(0, 1e-3, (2, consensus.T, consensus.n)), axis=1)
    x, u = m.rollout(kff, None, 1, latency=d)
    for k in (0, 3, 400, consensus.T - 1):
        hist = x[0][np.clip(np.arange(k - d, k), 0, None)]
        xs, us = m.from_step(k, x[0, k]).rollout(kff[:1, k:], None, 1, latency=d, history=hist)
        assert np.array_equal(xs[0], x[0, k:]) and np.array_equal(us[0], u[0, k:])


def test_from_step_refuses_bad_input(consensus):
    with pytest.raises(ValueError, match="first step"):
        consensus.model.from_step(consensus.T, consensus.x0)
    with pytest.raises(Exception, match="shape"):
        consensus.model.from_step(0, consensus.x0[:2])


# ----- the score --------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(k=st.integers(0, 200), seed=st.integers(0, 2**16), B=st.integers(1, 3))
def test_past_plus_future_robustness_is_that_of_the_concatenated_trace(navigation, k, seed, B):
    s = navigation
    rng = np.random.default_rng(seed)
    rp = Replanner(s, s.base_law, np.zeros((s.T, s.m)), ReplanSettings(**FAST))
    x_past = s.x0 + np.cumsum(rng.normal(0, 0.05, (k + 1, s.n)), axis=0)
    u_past = rng.normal(0, 0.5, (k, s.m))
    xs = x_past[-1] + np.cumsum(rng.normal(0, 0.05, (B, s.T - k + 1, s.n)), axis=1)
    xs[:, 0] = x_past[-1]
    us = rng.normal(0, 0.5, (B, s.T - k, s.m))
    J, C, rho = rp.score(x_past, u_past, xs, us)
    x = np.concatenate([np.broadcast_to(x_past[:k], (B, k, s.n)), xs], axis=1)
    u = np.concatenate([np.broadcast_to(u_past, (B, k, s.m)), us], axis=1)
    assert np.array_equal(rho, s.task.robustness(x))
    assert np.array_equal(C, s.cost(x, u))
    sub = forgiven_reference(s.task, x, k, rp.rho_req)
    gap = np.maximum(rp.rho_req - sub, 0.0)
    np.testing.assert_allclose(J, C + rp.lam * np.sum(gap ** 3, axis=-1), rtol=1e-12, atol=0)


def forgiven_reference(task, x, fixed, rho_req):
    """Slow reference of the penalised robustness of ``G`` and ``F`` subtasks.

    An ``F`` reads its samples as they are; a ``G`` reads those up to ``fixed`` raised to
    ``rho_req``.
    """
    r = task.psi_robustness(x)
    out = []
    for i, sub in enumerate(task.subtasks):
        col = r[..., i].copy()
        assert sub.op in ("G", "F")
        if sub.op == "G":
            col[..., :fixed + 1] = np.maximum(col[..., :fixed + 1], rho_req)
        out.append(sub.robustness_from_psi(col, task.dt))
    return np.stack(out, axis=-1)


def test_a_dip_in_the_past_leaves_the_future_of_its_subtask_penalised(navigation):
    """A past dip of the obstacle subtask is forgiven, its future still penalised (by hand).

    Navigation (goal F[0,10], obstacle G[0,inf] at (2.5, 2.0), radius 1.2): the past
    enters the obstacle (rho^psi = -0.1 at step 5). Future A keeps 1.5 m from its centre, B
    only 1.22 m. The trace robustness of the obstacle is -0.1 for both, so its penalty could
    not tell them apart; forgiven, A's is rho_req (no penalty) and B's 0.02 (penalised). The
    goal, a maximum, is never raised.
    """
    from stl_pi2_ros.deploy.replan import forgive, past_dips

    s = navigation
    rp = Replanner(s, s.base_law, np.zeros((s.T, s.m)), ReplanSettings(**FAST))
    k = 10
    x = np.empty((2, s.T + 1, s.n))
    x[:, :k + 1] = s.x0
    x[:, 5] = (2.5, 0.9)                                  # 1.1 m from the centre: -0.1
    x[0, k + 1:] = (2.5, 0.5)                             # A: 1.5 m
    x[1, k + 1:] = (2.5, 0.78)                            # B: 1.22 m
    rho_psi, sub, rho = s.task.evaluate(x)
    np.testing.assert_allclose(sub[:, 1], -0.1, atol=1e-12)
    assert past_dips(s.task, rho_psi[0], k, rp.rho_req) == (1,)
    assert past_dips(s.task, rho_psi[0], 4, rp.rho_req) == ()        # the dip is at step 5
    got = forgive(s.task, rho_psi.copy(), sub, k, rp.rho_req)
    assert got[0, 1] == rp.rho_req
    np.testing.assert_allclose(got[1, 1], 0.02, atol=1e-12)
    assert np.array_equal(got[:, 0], sub[:, 0])
    J, C, _ = rp.score(x[0, :k + 1], np.zeros((k, s.m)), x[:, k:], np.zeros((2, s.T - k, s.m)))
    P_goal = rp.lam * np.maximum(rp.rho_req - sub[:, 0], 0.0) ** 3
    np.testing.assert_allclose(J - C - P_goal, [0.0, rp.lam * (rp.rho_req - 0.02) ** 3],
                               rtol=1e-9, atol=1e-12)
    # a past without such a dip: nothing is raised, the very array comes back (the same bits)
    x[:, 5] = s.x0
    rho_psi, sub, _ = s.task.evaluate(x)
    assert past_dips(s.task, rho_psi[0], k, rp.rho_req) == ()
    assert forgive(s.task, rho_psi, sub, k, rp.rho_req) is sub


@settings(max_examples=20, deadline=None)
@given(k=st.integers(0, 1000), seed=st.integers(0, 2**16), B=st.integers(1, 4))
def test_forgiving_the_dipping_subtasks_alone_has_the_bits_of_the_whole_task(
        consensus, k, seed, B):
    """``Replanner._forgiven`` (a task of the dipping subtasks alone) equals ``forgive``.

    The same bits as ``forgive`` on the whole task's per-time robustness (consensus: G and
    F G subtasks, random traces that share their states up to ``k``, robots 1 and 2 at one
    point at step ``k // 2``: a dip of the pair distance).
    """
    from stl_pi2_ros.deploy.replan import forgive, past_dips

    s = consensus
    rp = Replanner(s, s.base_law, np.zeros((s.T, s.m)), ReplanSettings(**FAST))
    rng = np.random.default_rng(seed)
    x = np.broadcast_to(s.x0 + np.cumsum(rng.normal(0, 0.02, (s.T + 1, s.n)), axis=0),
                        (B, s.T + 1, s.n)).copy()
    x[:, k + 1:] += np.cumsum(rng.normal(0, 0.02, (B, s.T - k, s.n)), axis=1)
    x[:, k // 2, 2:4] = x[:, k // 2, 0:2]
    rho_psi, sub, _ = s.task.evaluate(x)
    dips = past_dips(s.task, rho_psi[0], k, rp.rho_req)
    assert dips
    want = forgive(s.task, rho_psi.copy(), sub, k, rp.rho_req)
    assert np.array_equal(rp._forgiven(x, sub, dips, k), want)


def test_better_never_trades_robustness_for_cost():
    assert better(1.0, 0.03, 2.0, 0.03)              # cheaper, as robust
    assert not better(1.0, 0.029, 2.0, 0.03)         # cheaper, less robust
    assert not better(2.0, 0.05, 1.0, 0.03)          # more robust, dearer: J decides
    assert not better(1.0, 0.03, 1.0, 0.03)          # a tie keeps the incumbent
    assert not better(float("nan"), 0.1, 1.0, 0.0)
    assert better(5.0, -1.0, float("nan"), float("nan"))


# ----- without noise, latency or offsets --------------------------------------------------------
def test_closed_loop_without_replanning_is_the_training_rollout(consensus_run):
    run = load_run(consensus_run[0])
    s = run.scenario
    x, u, book = closed_loop(s, run.law, run.kff)
    xr, ur = s.rollout(run.theta, base_law=run.law)
    assert np.array_equal(x, xr[0]) and np.array_equal(u, ur[0])
    assert book.replans == 0


@pytest.mark.parametrize("which", ["nav_run", "consensus_run"])
def test_nominal_replanning_keeps_the_learned_robustness(which, request):
    run = load_run(request.getfixturevalue(which)[0])
    s = run.scenario
    rho_train = run.expected["robustness"]
    rp = Replanner(s, run.law, run.kff, ReplanSettings(**FAST), seed=0)
    x, u, book = closed_loop(s, run.law, run.kff, replanner=rp)
    rho = float(s.task.robustness(x))
    assert rho >= rho_train - 1e-3
    # the predictions come true: the last plan's predicted whole trace is the one driven
    assert rp.plan.predicted["robustness"] == pytest.approx(rho, abs=1e-12)
    # and the score never rose: each cycle's incumbent is the previous cycle's choice
    xl, ul = s.rollout(run.theta, base_law=run.law)
    J_learned = rp.score(xl[0, :1], ul[0, :0], xl, ul)[0][0]
    J_final = rp.score(x[:1], u[:0], x[None], u[None])[0][0]
    assert J_final <= J_learned
    assert book.replans == rp.cycles >= s.T // rp.period - 1


def test_a_plan_already_optimal_is_kept_bit_for_bit(nav_run):
    # one cycle whose candidates are all worse: the incumbent is handed on unchanged
    run = load_run(nav_run[0])
    s = run.scenario
    rp = Replanner(s, run.law, run.kff, ReplanSettings(replan_cov=10.0, **FAST), seed=0)
    plan = rp.replan(s.x0[None], np.zeros((0, s.m)))
    assert not plan.predicted["improved"]
    assert np.array_equal(plan.kff, run.kff[plan.first_step:])
    assert plan.predicted["J"] == plan.predicted["J0"]


def test_latency_prediction_comes_true(consensus_run):
    run = load_run(consensus_run[0])
    s = run.scenario
    rp = Replanner(s, run.law, run.kff, ReplanSettings(**FAST), latency_steps=3)
    x, u, _ = closed_loop(s, run.law, run.kff, latency_steps=3, replanner=rp)
    assert rp.plan.predicted["robustness"] == pytest.approx(float(s.task.robustness(x)),
                                                            abs=1e-12)


def test_predict_to_integrates_the_sent_commands(navigation):
    s = navigation
    rp = Replanner(s, s.base_law, np.zeros((s.T, s.m)), ReplanSettings(**FAST))
    rng = np.random.default_rng(1)
    u = rng.normal(0, 0.5, (7, s.m))
    x = rp.predict_to(s.x0[None], u)
    ref = [s.x0]
    for t in range(7):
        ref.append(ref[-1] + s.dt * u[t])          # no drift on the navigation task
    np.testing.assert_allclose(x, np.array(ref), rtol=0, atol=1e-15)


# ----- reproducibility, per-robot blocks, settings ---------------------------------------------
def test_a_cycle_is_reproducible_and_its_own_stream(consensus_run):
    run = load_run(consensus_run[0])
    s = run.scenario
    plans = []
    for cycle in (0, 0, 1):
        rp = Replanner(s, run.law, run.kff, ReplanSettings(**FAST), seed=3)
        rp.cycles = cycle
        x_obs = s.x0[None] + 0.01
        plans.append(rp.replan(x_obs, np.zeros((0, s.m))))
    assert np.array_equal(plans[0].kff, plans[1].kff)
    assert plans[0].predicted["improved"] and not np.array_equal(plans[0].kff, plans[2].kff)


def test_learning_robots_keeps_each_robot_block_separate(consensus_run):
    run = load_run(consensus_run[0])
    s = run.scenario
    rp = Replanner(s, run.law, run.kff, ReplanSettings(**FAST), learning="robots")
    assert rp.config.cov_structure == "per_robot"
    plan = rp.replan(s.x0[None] + 0.01, np.zeros((0, s.m)))
    assert plan.kff.shape == (s.T - rp.delay, s.m)
    central = Replanner(s, run.law, run.kff, ReplanSettings(**FAST))
    assert not np.array_equal(plan.kff, central.replan(s.x0[None] + 0.01,
                                                       np.zeros((0, s.m))).kff)


# ----- the pre-start cycle's refinement -------------------------------------------------------
def prestart(run, **kw):
    s = run.scenario
    rp = Replanner(s, run.law, run.kff, ReplanSettings(**{**FAST, **kw}), seed=2,
                   latency_steps=3)
    return rp, rp.replan(s.x0[None] + 0.01, np.zeros((0, s.m)), first_step=0)


def test_the_refinement_starts_after_the_broad_search_and_never_makes_it_worse(consensus_run):
    run = load_run(consensus_run[0])
    _, broad = prestart(run, replan_refine_iterations=0)
    _, refined = prestart(run, replan_refine_iterations=6)
    assert broad.predicted["iterations"] == FAST["replan_initial_iterations"]
    assert refined.predicted["iterations"] == FAST["replan_initial_iterations"] + 6
    assert refined.predicted["J0"] == broad.predicted["J0"]
    assert refined.predicted["J"] <= broad.predicted["J"]
    assert refined.predicted["robustness"] >= broad.predicted["robustness"]
    # a later cycle has no refinement: the same plan whatever replan_refine_iterations says
    s = run.scenario
    later = [Replanner(s, run.law, run.kff, ReplanSettings(**FAST, replan_refine_iterations=r),
                       seed=2).replan(s.x0[None] + 0.01, np.zeros((5, s.m))) for r in (0, 6)]
    assert np.array_equal(later[0].kff, later[1].kff)


def test_the_refinement_halves_the_covariance_after_each_iteration_without_gain(
        consensus_run, monkeypatch):
    import stl_pi2_ros.deploy.replan as replan_module
    from stl_pi2_ros.core.pi2 import PI2

    run = load_run(consensus_run[0])
    factors = []
    scale = PI2.scale_cov
    monkeypatch.setattr(PI2, "scale_cov", lambda self, f: (factors.append(f), scale(self, f)))
    prestart(run, replan_refine_iterations=4)
    broad_and_refined = len(factors)
    # nothing is ever better: every refinement iteration halves, the broad search never does
    factors.clear()
    monkeypatch.setattr(replan_module, "better", lambda *a: False)
    _, plan = prestart(run, replan_refine_iterations=4)
    assert factors == [replan_module.REFINE_SHRINK] * 4 and replan_module.REFINE_SHRINK == 0.5
    assert broad_and_refined <= 4
    assert not plan.predicted["improved"]
    assert np.array_equal(plan.kff, run.kff)


def test_scale_cov_scales_every_block_and_refuses_a_bad_factor():
    from stl_pi2_ros.core.pi2 import PI2, PI2Config

    cfg = PI2Config(samples=4, iterations=2, cov_init=2e-3)
    pi2 = PI2(np.zeros((5, 4)), cfg, [np.random.default_rng(0), np.random.default_rng(1)],
              groups=[[0, 1], [2, 3]])
    before = pi2.cov.copy()
    pi2.scale_cov(0.25)
    np.testing.assert_array_equal(pi2.cov, before * 0.25)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="factor"):
            pi2.scale_cov(bad)


@pytest.mark.parametrize("key,value", [("replan_period", 0), ("replan_iterations", 0),
                                       ("replan_samples", 1), ("replan_cov", -1.0),
                                       ("replan_margin", -0.1), ("replan_delay", float("nan")),
                                       ("replan_lam", 0.0), ("replan_initial_iterations", 1.5),
                                       ("replan_budget", 0.0), ("replan_budget", float("inf")),
                                       ("replan_refine_iterations", -1),
                                       ("replan_refine_iterations", 2.0)])
def test_bad_settings_are_refused_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=f"^{key} = "):
        ReplanSettings(**{key: value})


def test_period_and_delay_in_steps():
    st_ = ReplanSettings(replan_period=0.2, replan_delay=0.05)
    assert st_.period_steps(0.01) == 20 and st_.delay_steps(0.01) == 5
    assert st_.period_steps(0.05) == 4 and st_.delay_steps(0.05) == 1
    assert ReplanSettings(replan_delay=0.0).delay_steps(0.01) == 1
    assert ReplanSettings(replan_delay=0.051).delay_steps(0.01) == 6


def test_the_default_delay_is_half_in_virtual_time_of_what_it_is_in_real_time():
    d = ReplanSettings()
    assert d.replan_delay is None
    assert d.delay_steps(0.01) == 5 and d.delay_steps(0.01, real_time=True) == 10
    assert d.delay_steps(0.05) == 1 and d.delay_steps(0.05, real_time=True) == 2
    given = ReplanSettings(replan_delay=0.03)                  # as given in both
    assert given.delay_steps(0.01) == given.delay_steps(0.01, real_time=True) == 3


def test_the_budget_is_four_fifths_of_the_delay_in_whole_steps_unless_given():
    assert ReplanSettings().budget(0.01) == pytest.approx(0.08)       # the real-time delay
    assert ReplanSettings(replan_delay=0.051).budget(0.01) == pytest.approx(0.8 * 0.06)
    assert ReplanSettings(replan_delay=0.0).budget(0.01) == pytest.approx(0.008)   # a = 1
    assert ReplanSettings(replan_budget=0.3).budget(0.01) == 0.3


class TickClock:
    """A clock that advances one second per reading.

    A deadline ``t`` is passed at the ``t``-th reading.
    """

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        self.t += 1.0
        return self.t


def test_a_cycle_past_its_deadline_is_a_cycle_of_the_iterations_it_ran(consensus_run):
    """A deadline cuts the cycle after the iteration under way.

    Its plan is, to the bit, that of a cycle asked for that many iterations; at least one
    always runs; far deadlines and None change nothing.
    """
    run = load_run(consensus_run[0])
    s = run.scenario
    x_obs = s.x0[None] + 0.01

    def cycle(deadline, **settings):
        settings = {**FAST, "replan_iterations": 3, **settings}
        rp = Replanner(s, run.law, run.kff, ReplanSettings(**settings), seed=3)
        rp.clock = TickClock()
        return rp, rp.replan(x_obs, np.zeros((0, s.m)), deadline=deadline)

    n = 3
    full_rp, full = cycle(None)
    assert full.predicted["iterations"] == n and full_rp.cut == 0
    far_rp, far = cycle(1e9)
    assert np.array_equal(far.kff, full.kff) and far_rp.cut == 0
    # the clock is read 6 times per sampling iteration (around ask, rollout, score and tell),
    # from reading 1: the first ends at 6, 5 after it began. No iteration starts that would
    # end at or after the deadline, judged by the mean so far: 0 and 11 (6 + 5) cut after the
    # first; 12 lets the second run; it ends at 12, the mean is then 5.5, and 17 (< 17.5) cuts
    # the third
    for deadline, ran in ((0.0, 1), (11.0, 1), (12.0, 2), (17.0, 2)):
        rp, cut = cycle(deadline)
        alone = cycle(None, replan_iterations=ran)[1]
        assert cut.predicted["iterations"] == ran and rp.cut == 1
        assert np.array_equal(cut.kff, alone.kff)
        assert cut.predicted["J"] == alone.predicted["J"]
    assert not np.array_equal(cycle(0.0)[1].kff, full.kff)


def test_the_launch_defaults_are_the_settings_defaults(launch_module):
    """deploy.launch.py's replan_* defaults are ReplanSettings' (0 / -1: the derived ones)."""
    mod = launch_module("deploy")
    d = ReplanSettings()
    derived = {"replan_cov": 0.0, "replan_lam": 0.0, "replan_budget": 0.0, "replan_margin": -1.0,
               "replan_delay": -1.0, "replan_initial_cov": 0.0}
    for name, (text, kind, _) in mod.REPLAN_ARGUMENTS.items():
        value = getattr(d, name)
        assert kind(text) == (derived[name] if value is None else value), name
    assert set(mod.REPLAN_ARGUMENTS) == {f.name for f in dataclasses.fields(ReplanSettings)}


def test_the_default_margin_is_twice_rho_min(nav_run):
    assert ReplanSettings().margin(0.02) == pytest.approx(0.04)
    assert ReplanSettings().margin(-0.5) == 0.0                 # a task without a requirement
    assert ReplanSettings(replan_margin=0.0).margin(0.02) == 0.0   # explicit: as given
    run = load_run(nav_run[0])
    s = run.scenario
    rp = Replanner(s, run.law, run.kff, ReplanSettings(**FAST))
    assert rp.margin == 2.0 * s.rho_min and rp.rho_req == s.rho_min + 2.0 * s.rho_min


# ----- the plan book, against an injected clock ------------------------------------------------
def _plan(pid, first, T=10, m=2, value=None, stamp_ns=0):
    kff = np.full((T - first, m), float(pid if value is None else value))
    kff[:, 1] = np.arange(first, T)                 # column 1 names the step a row is for
    return Plan(pid, first, kff, stamp_ns=stamp_ns)


def test_plans_switch_at_step_boundaries_only():
    dt, T = 0.01, 10
    clock = StepClock(dt, T)
    clock.start(1_000)
    book = PlanBook(np.zeros((T, 2)))
    now = clock.stamp_ns(2)
    assert book.feedforward(clock.step_at(now), now)[0] == 0.0
    # a plan for step 3 arrives in the middle of step 2: step 2 keeps the learned plan
    assert book.offer(_plan(1, 3, stamp_ns=clock.stamp_ns(1)))
    mid = now + seconds_to_ns(dt / 2)
    assert book.feedforward(clock.step_at(mid), mid)[0] == 0.0
    k3 = clock.stamp_ns(3)
    row = book.feedforward(clock.step_at(k3), k3)
    assert row[0] == 1.0 and row[1] == 3.0
    assert book.replans == 1 and book.latency_stats() == {"median": 20.0, "max": 20.0}
    assert book.adopted_steps == [3]


def test_a_late_plan_is_used_from_the_current_step_with_its_first_rows_dropped():
    book = PlanBook(np.zeros((10, 2)))
    book.offer(_plan(1, 2, stamp_ns=0))
    row = book.feedforward(6, seconds_to_ns(0.06))    # arrived after its step 2: used at 6
    assert row[0] == 1.0 and row[1] == 6.0
    assert book.feedforward(7, seconds_to_ns(0.07))[1] == 7.0
    assert book.latency_stats()["max"] == pytest.approx(60.0)
    assert book.adopted_steps == [6]                   # where it took effect, not step 2


def test_newest_due_plan_wins_and_stale_plans_are_ignored():
    book = PlanBook(np.zeros((10, 2)))
    assert book.offer(_plan(2, 1)) and book.offer(_plan(3, 2)) and book.offer(_plan(4, 8))
    assert not book.offer(_plan(3, 2))                # not newer than a pending one
    assert book.feedforward(2, 0)[0] == 3.0           # 3 beats 2; 4 waits for step 8
    assert [p.plan_id for p in book.pending] == [4]
    assert not book.offer(_plan(1, 5))                # older than the one in force
    assert not book.offer(_plan(9, 5, T=12))          # another horizon
    assert book.refused == 3
    assert book.feedforward(7, 0)[0] == 3.0 and book.feedforward(8, 0)[0] == 4.0


def test_a_stopped_replanner_leaves_the_last_plan_to_the_horizon():
    book = PlanBook(np.zeros((10, 2)))
    book.offer(_plan(1, 2))
    rows = [book.feedforward(k, k) for k in range(10)]    # no plan after the first
    assert [r[0] for r in rows] == [0.0, 0.0] + [1.0] * 8
    assert [r[1] for r in rows[2:]] == list(range(2, 10))
    with pytest.raises(ValueError):
        book.feedforward(1, 0)                             # time does not run backwards


def test_controller_core_follows_the_plans(nav_run):
    run = load_run(nav_run[0])
    s = run.scenario
    core = ControllerCore(run, s.robots[0], CommandSettings(cmd_frame="world"), add_drift=False,
                          pose_timeout=1.0, topics={r: f"/{r}/pose" for r in s.robots},
                          sync=False)
    t0 = 10 ** 9
    core.on_start(t0)
    step = seconds_to_ns(s.dt)
    core.on_pose(s.robots[0], *s.x0, 0.0, t0, t0)
    base = core.on_tick(t0).u
    np.testing.assert_array_equal(base, core.policy.command(s.x0, 0))
    plan_kff = run.kff[1:] + 0.3
    assert core.on_plan(Plan(1, 1, plan_kff, stamp_ns=t0))
    core.on_pose(s.robots[0], *s.x0, 0.0, t0 + step, t0 + step)
    u1 = core.on_tick(t0 + step).u
    np.testing.assert_array_equal(u1, core.policy.command(s.x0, 1, plan_kff[0]))
    assert core.plans.replans == 1
    core.on_start(t0 + 10 ** 9)                            # a new start: the learned plan
    assert core.plans.current.plan_id == 0


# ----- the one-process evaluation ----------------------------------------------------------------
def test_evaluate_replan_without_replanning_gives_evaluates_figures(nav_run):
    run = load_run(nav_run[0])
    s = run.scenario
    cond = Conditions(latency=0.05, noise_std=0.1, start_offset=0.05)
    a = evaluate(s, run.theta, runs=4, seed=2, conditions=cond)
    b = evaluate_replan(s, run.theta, runs=4, seed=2, conditions=cond, replan=False)
    np.testing.assert_allclose(b["robustness"], a["robustness"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b["cost"], a["cost"], rtol=0, atol=1e-12)
    assert b["replan"] is None
    c = evaluate_replan(s, run.theta, runs=2, seed=2, conditions=cond,
                        settings=ReplanSettings(**FAST))
    assert c["replan"]["replans"] >= s.T // 4 - 1
    # in virtual time a plan arrives exactly at its first step: the default delay there, 0.05 s
    assert c["replan"]["plan_latency_ms"]["max"] == pytest.approx(50.0)
    assert set(a) - {"x"} <= set(c)


def test_evaluate_replan_in_worker_processes_gives_the_same_bits(nav_run):
    """``jobs=2`` (joblib workers, one thread each) against the runs in order, in this process."""
    run = load_run(nav_run[0])
    s = run.scenario
    cond = Conditions(noise_std=0.2, start_offset=0.2)
    kw = dict(runs=3, seed=5, conditions=cond, settings=ReplanSettings(**FAST))
    done = []
    a = evaluate_replan(s, run.theta, **kw)
    b = evaluate_replan(s, run.theta, jobs=2, progress=done.append, **kw)
    assert a["robustness"] == b["robustness"] and a["cost"] == b["cost"]
    assert a["replan"] == b["replan"]
    assert done == [0, 1, 2]
    with pytest.raises(ConfigError, match="jobs = 0"):
        evaluate_replan(s, run.theta, jobs=0, **kw)


def test_cli_evaluate_replan(nav_run, run_copy, capsys):
    import json

    from stl_pi2_ros import cli

    run_dir = run_copy(nav_run[0])
    assert cli.main(["evaluate", str(run_dir), "--runs", "2", "--noise", "0.1", "--replan",
                     "--replan-iterations", "1", "--replan-samples", "4",
                     "--replan-initial-iterations", "1", "--quiet"]) == 0
    res = json.loads((run_dir / "evaluation.json").read_text())
    assert res["replan"]["replan_samples"] == 4 and res["replan"]["replans"] > 0
    assert "replanning every 0.2 s" in capsys.readouterr().out
    assert cli.main(["evaluate", str(run_dir), "--replan", "--replan-period", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["stl-pi2: error: replan_period = 0.0: expected a finite number of seconds > 0"]
    assert cli.main(["evaluate", str(run_dir), "--jobs", "2"]) == 2
    assert "--jobs 2: expected an integer >= 1, with --replan" in capsys.readouterr().err


WARM_UP_PROBE = r"""
import sys
import numba.core.dispatcher as dispatcher
import numpy as np
from stl_pi2_ros.deploy.replan import ReplanSettings, Replanner
from stl_pi2_ros.scenario.loader import load_scenario

s = load_scenario(sys.argv[1])
rp = Replanner(s, s.base_law, np.zeros((s.T, s.m)),
               ReplanSettings(replan_iterations=2, replan_samples=8,
                              replan_initial_iterations=2, replan_refine_iterations=0))
rp.replan(s.x0[None], np.zeros((0, s.m)), first_step=0)
if sys.argv[2] == "warm":
    rp.warm_up()
loads = []
original = dispatcher._DispatcherBase._compile_for_args
def counted(self, *args, **kwargs):
    loads.append(self.py_func.__name__)
    return original(self, *args, **kwargs)
dispatcher._DispatcherBase._compile_for_args = counted
k = 20
x = np.tile(s.x0, (k + 1, 1))
x[k // 2, 2:4] = x[k // 2, 0:2]            # robots 1 and 2 at one point: a past dip
plan = rp.replan(x, np.zeros((k, s.m)), first_step=k + 10)
assert plan.first_step == k + 10
print(",".join(loads))
"""


def test_warm_up_loads_every_kernel_of_a_first_cycle_after_the_start(tmp_path):
    """After ``warm_up``, a first cycle from ``k > 0`` loads no kernel; without it, it does.

    In a fresh process, after the pre-start cycle, the cycle having a past dip (the forgiving
    path). Without ``warm_up`` the same cycle loads kernels, so the check can fail.
    """
    import subprocess
    import sys

    config = str(Path(__file__).resolve().parents[1] / "config" / "consensus.yaml")

    def loads(mode):
        out = subprocess.run([sys.executable, "-c", WARM_UP_PROBE, config, mode],
                             capture_output=True, text=True, timeout=300, check=True)
        return [n for n in out.stdout.strip().split(",") if n]

    assert loads("warm") == []
    cold = loads("cold")
    assert cold, "a first cycle without warm_up should have loaded kernels"

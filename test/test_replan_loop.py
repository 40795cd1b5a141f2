"""The replanner's protocol (``deploy.replan_loop.ReplanLoop``) and its partners, without ROS.

Against an injected clock: the trace assembled by step from poses and inputs, the pre-start
cycle (before the start, from the measured start, stamped "the start"), when a cycle is due in
lockstep and in real time, the first step and stamp of each plan, the lockstep
acknowledgements held back until the cycle's plan is out; the controller keeping a plan that
came before the start and waiting for it in lockstep; the monitor's ``replans`` and
``plan_latency_ms``; the plant's barrier going on without a replanner that has gone; the
plant's draws being ``stl-pi2 evaluate``'s.
"""

import numpy as np
import pytest

from stl_pi2_ros.core.conditions import Conditions
from stl_pi2_ros.core.streams import evaluation_offset_rng, evaluation_rng
from stl_pi2_ros.deploy.barrier import MONITOR, REPLANNER, CommandBarrier
from stl_pi2_ros.deploy.closed_loop import closed_loop
from stl_pi2_ros.deploy.controller import CommandSettings, ControllerCore
from stl_pi2_ros.deploy.monitor import MonitorCore
from stl_pi2_ros.deploy.plant import PlantCore
from stl_pi2_ros.deploy.replan import Plan, ReplanSettings, Replanner
from stl_pi2_ros.deploy.replan_loop import PRESTART_STAMP, ReplanLoop
from stl_pi2_ros.deploy.run import load_run
from stl_pi2_ros.deploy.timing import seconds_to_ns
from stl_pi2_ros.training.deployment import starts

MS = 1_000_000
T0 = 5_000 * MS                                   # a start that is not 0


def STEP(s):
    return seconds_to_ns(s.dt)


class FakeReplanner:
    """Records each cycle's arguments; plans a constant feedforward (the schedule is tested)."""

    def __init__(self, scenario, period=20, delay=5, latency=0, settings=None):
        self.scenario = scenario
        self.period, self.delay, self.latency = period, delay, latency
        self.settings = settings or ReplanSettings()
        self.clock = lambda: 100.0
        self.calls = []
        self.deadlines = []
        self.warmed = 0

    def warm_up(self):
        self.warmed += 1

    def replan(self, x_obs, u_sent, first_step=None, deadline=None):
        s = self.scenario
        k = len(u_sent)
        first = k + self.delay if first_step is None else first_step
        self.calls.append((np.array(x_obs), np.array(u_sent), first))
        self.deadlines.append(deadline)
        if first >= s.T:
            return None
        return Plan(len(self.calls), first, np.zeros((s.T - first, s.m)),
                    pose_step=len(x_obs) - 1)


def feed_step(loop, s, x, k, now):
    """Feed the poses of step ``k`` (``x (n,)``), stamped with its time."""
    for i, r in enumerate(s.robots):
        loop.on_pose(r, x[2 * i], x[2 * i + 1], 0.0, T0 + k * STEP(s), now)


def feed_inputs(loop, s, u, k):
    for i, r in enumerate(s.robots):
        loop.on_input(r, T0 + k * STEP(s), u[2 * i:2 * i + 2])


def test_the_pre_start_cycle_runs_once_every_pose_is_in_and_is_stamped_the_start(consensus):
    s = consensus
    fake = FakeReplanner(s)
    loop = ReplanLoop(fake, sync=True)
    loop.on_pose(s.robots[0], 1.0, 2.0, 0.0, 0, 100)
    assert loop.poll(100) == [] and fake.calls == []          # robot2, robot3 not yet
    x0 = s.x0 + 0.01
    feed_step(loop, s, x0, 0, 200)
    plans = loop.poll(200)
    assert [p.first_step for p in plans] == [0] and plans[0].stamp_ns == PRESTART_STAMP
    x_obs, u_sent, first = fake.calls[0]
    np.testing.assert_array_equal(x_obs, x0[None])            # the latest poses: the start
    assert u_sent.shape == (0, s.m) and first == 0
    assert fake.warmed == 1                                   # the kernels, while robots wait
    assert loop.poll(300) == [] and len(fake.calls) == 1      # once; no start, no cycle
    assert fake.warmed == 1
    assert loop.take_acks() == []


def test_lockstep_cycles_their_trace_first_steps_stamps_and_acks(consensus):
    s = consensus
    d = 3
    fake = FakeReplanner(s, period=20, delay=5, latency=d)
    loop = ReplanLoop(fake, sync=True)
    rng = np.random.default_rng(1)
    xs = s.x0 + np.cumsum(rng.normal(0, 0.01, (s.T + 1, s.n)), axis=0)
    us = rng.normal(0, 0.3, (s.T, s.m))
    feed_step(loop, s, xs[0], 0, 0)
    loop.poll(0)
    loop.on_start(T0)
    acked, plans = [], []
    for k in range(s.T + 1):
        now = T0 + k * STEP(s)
        feed_step(loop, s, xs[k], k, now)
        if k == 40:                                            # a cycle's step: inputs first
            assert loop.poll(now) == [] and loop.take_acks() == []
        if k > 0:
            feed_inputs(loop, s, us[k - 1], k - 1)
        got = loop.poll(now)
        acks = loop.take_acks()
        if k == 40:                  # its plan comes with the ack (the node sends it first)
            assert [p.first_step for p in got] == [45] and acks == [now]
        plans += got
        acked += acks
    assert acked == [T0 + k * STEP(s) for k in range(s.T)]     # every step, in order, once
    cycles = fake.calls[1:]
    assert [len(u) for _, u, _ in cycles] == list(range(20, s.T - 5, 20))
    for (x_obs, u_sent, first), p in zip(cycles, plans):
        k = len(u_sent)
        assert first == k + 5 == p.first_step
        assert p.stamp_ns == T0 + k * STEP(s)                  # the time of the step planned from
        np.testing.assert_array_equal(x_obs, xs[:k - d + 1])   # the poses the controllers have
        np.testing.assert_array_equal(u_sent, us[:k])
    assert loop.finished and loop.held == 0


def test_real_time_cycles_follow_the_clock_and_the_inputs_that_are_in(consensus):
    s = consensus
    fake = FakeReplanner(s, period=20, delay=5)
    loop = ReplanLoop(fake, sync=False)
    x = s.x0.copy()
    feed_step(loop, s, x, -1, T0 - 50 * MS)                    # before the start
    loop.poll(T0 - 50 * MS)
    loop.on_start(T0)
    u = np.full(s.m, 0.1)
    for k in range(0, 33):
        feed_step(loop, s, x, k, T0 + k * STEP(s))
        if k > 0 and k - 1 < 17:                               # inputs stop after step 16
            feed_inputs(loop, s, u if k - 1 == 16 else 0 * u, k - 1)
    assert loop.poll(T0 + 19 * STEP(s)) == []                  # step 19: not yet the cycle's
    plans = loop.poll(T0 + 33 * STEP(s) + 1)                   # the clock is past step 20
    assert len(plans) == 1
    x_obs, u_sent, first = fake.calls[-1]
    assert len(u_sent) == 33 and first == 38 and x_obs.shape[0] == 33   # k: the clock's step
    np.testing.assert_array_equal(u_sent[16:], np.tile(u, (17, 1)))     # held after step 16
    assert loop.held_inputs == s.R * (33 - 17)                 # (robot, step) pairs
    assert plans[0].stamp_ns == T0 + 33 * STEP(s)
    assert loop.next_cycle == 40                               # the next multiple after 33
    assert loop.poll(T0 + 39 * STEP(s)) == []
    assert loop.take_acks() == []                              # nobody waits in real time
    # 13 steps late, past the budget (0.8 of the default 0.1 s delay): the cycle gave step 20
    # up, with a whole budget from its start on the replanner's clock; the pre-start cycle has
    # no deadline (the robots wait for it)
    assert fake.deadlines == [None, 100.0 + 0.08]
    assert loop.late_cycles == 1


def _real_time_loop(s, fake):
    loop = ReplanLoop(fake, sync=False)
    feed_step(loop, s, s.x0, -1, T0 - 50 * MS)
    loop.poll(T0 - 50 * MS)
    loop.on_start(T0)
    return loop


def test_a_real_time_cycle_that_starts_late_keeps_its_scheduled_first_step(consensus):
    """Late in its budget, a cycle still plans for ``K + a``: what is left is its budget."""
    s = consensus
    fake = FakeReplanner(s, period=20, delay=5)
    loop = _real_time_loop(s, fake)
    u = np.zeros(s.m)
    for k in range(0, 24):
        feed_step(loop, s, s.x0, k, T0 + k * STEP(s))
        if k > 0:
            feed_inputs(loop, s, u, k - 1)
    now = T0 + 23 * STEP(s) + 2 * MS                           # 32 ms into the cycle's time
    plans = loop.poll(now)
    x_obs, u_sent, first = fake.calls[-1]
    assert len(u_sent) == 23 and x_obs.shape[0] == 24          # from the clock's step 23 ...
    assert first == 25 == plans[0].first_step                  # ... for step 20's first step
    assert plans[0].stamp_ns == T0 + 20 * STEP(s)              # the step its delay counts from
    assert fake.deadlines[-1] == pytest.approx(100.0 + 0.08 - 0.032)
    assert loop.next_cycle == 40 and loop.late_cycles == 0


@pytest.mark.parametrize("late_ms", [0, 1, 7, 31, 44, 79])
def test_real_time_plans_take_effect_every_period_however_late_their_cycles_start(
        consensus, late_ms):
    """Cycles late by up to the budget: first steps ``K + a`` exactly, one per period."""
    s = consensus
    fake = FakeReplanner(s, period=20, delay=10)
    loop = _real_time_loop(s, fake)
    rng = np.random.default_rng(late_ms)
    u = np.zeros(s.m)
    plans = []
    for k in range(0, s.T + 1):
        feed_step(loop, s, s.x0, k, T0 + k * STEP(s))
        if k > 0:
            feed_inputs(loop, s, u, k - 1)
        if k % 20 == 0 and k > 0:                               # a poll per cycle, late by
            late = int(rng.integers(0, late_ms + 1)) * MS       # up to late_ms
            plans += loop.poll(T0 + k * STEP(s) + late)
    firsts = [p.first_step for p in plans]
    assert firsts == list(range(30, s.T, 20))                   # 30, 50, ..., 990
    assert loop.late_cycles == 0 and loop.finished


def test_a_cycle_past_its_budget_gives_its_step_up_and_the_schedule_resumes(consensus):
    s = consensus
    fake = FakeReplanner(s, period=20, delay=10)
    loop = _real_time_loop(s, fake)
    u = np.zeros(s.m)
    plans = []
    for k in range(0, 70):
        feed_step(loop, s, s.x0, k, T0 + k * STEP(s))
        if k > 0:
            feed_inputs(loop, s, u, k - 1)
        if k in (20, 48, 60):                                   # the second 8 steps late
            plans += loop.poll(T0 + k * STEP(s) + 1 * MS)
    assert [p.first_step for p in plans] == [30, 58, 70]       # 40 + 10 given up for 48 + 10
    assert [p.stamp_ns for p in plans] == [T0 + k * STEP(s) for k in (20, 48, 60)]
    assert loop.late_cycles == 1


def test_lockstep_cycles_have_no_deadline(consensus):
    s = consensus
    fake = FakeReplanner(s, period=20, delay=5, settings=ReplanSettings(replan_budget=0.01))
    loop = ReplanLoop(fake, sync=True)
    x = s.x0.copy()
    feed_step(loop, s, x, -1, T0 - 50 * MS)
    loop.poll(T0 - 50 * MS)
    loop.on_start(T0)
    for k in range(0, 45):
        feed_step(loop, s, x, k, T0 + k * STEP(s))
        if k > 0:
            feed_inputs(loop, s, np.zeros(s.m), k - 1)
        loop.poll(T0 + k * STEP(s))
    assert len(fake.deadlines) == 3 and fake.deadlines == [None] * 3    # pre-start, 20, 40


def test_closed_loop_is_the_loop_fed_as_the_nodes_are(nav_run):
    """``closed_loop`` with a replanner equals feeding ``ReplanLoop`` by hand."""
    run = load_run(nav_run[0])
    s = run.scenario
    st = ReplanSettings(replan_iterations=1, replan_samples=4, replan_initial_iterations=2,
                        replan_period=0.5)
    c = Conditions(noise_std=0.2, start_offset=0.1)
    noise = c.noise(evaluation_rng(3), 1, s.T, s.R)[0]
    x0 = starts(s, c, evaluation_offset_rng(3), 1)[0]
    rp = Replanner(s, run.law, run.kff, st, seed=3)
    x, u, book = closed_loop(s, run.law, run.kff, x0=x0, noise=noise, replanner=rp)
    plans = book.replans
    assert plans == 1 + len(range(rp.period, s.T - rp.delay, rp.period))
    # the same loop, poses and inputs in the nodes' order, replays the same plans
    loop = ReplanLoop(Replanner(s, run.law, run.kff, st, seed=3), sync=True)
    feed = ReplanLoop.on_pose
    for i, r in enumerate(s.robots):
        feed(loop, r, x[0, 2 * i], x[0, 2 * i + 1], 0.0, 0, 0)
    got = loop.poll(0)
    loop.on_start(0)
    for k in range(s.T):
        for i, r in enumerate(s.robots):
            feed(loop, r, x[k, 2 * i], x[k, 2 * i + 1], 0.0, k * STEP(s), k * STEP(s))
            if k:
                loop.on_input(r, (k - 1) * STEP(s), u[k - 1, 2 * i:2 * i + 2])
        got += loop.poll(k * STEP(s))
    assert len(got) == plans
    rows = np.empty_like(run.kff)                  # the feedforward in force at each step
    for p in got:
        rows[p.first_step:] = p.kff
    again = np.array([s.model.commands(x[k][None], k, rows[k][None], run.law.code,
                                       run.law.gain)[0] for k in range(s.T)])
    np.testing.assert_array_equal(again, u)


def test_the_controller_keeps_a_pre_start_plan_and_waits_for_it_in_lockstep(nav_run):
    run = load_run(nav_run[0])
    s = run.scenario
    r = s.robots[0]
    core = ControllerCore(run, r, CommandSettings(), add_drift=True, pose_timeout=1.0,
                          topics={r: f"/{r}/pose"}, sync=True, wait_for_plan=True)
    core.on_start(T0)
    assert core.on_pose(r, *s.x0[:2], 0.0, T0, T0) is None     # step 0 waits for the plan
    kff = np.full((s.T, s.m), 0.25)
    assert core.on_plan(Plan(1, 0, kff, stamp_ns=PRESTART_STAMP))
    cmd = core.on_tick(T0 + 2 * MS)
    assert cmd is not None and cmd.step == 0
    assert core.plans.current.plan_id == 1
    assert core.plans.latencies_ms == [0.0]     # from t0 to step 0 (lockstep: its time)
    # a plan before the start is kept for the start's book
    late = ControllerCore(run, r, CommandSettings(), add_drift=True, pose_timeout=1.0,
                          topics={r: f"/{r}/pose"}, sync=True)
    assert late.on_plan(Plan(1, 0, kff, stamp_ns=PRESTART_STAMP))
    late.on_start(T0)
    late.on_pose(r, *s.x0[:2], 0.0, T0, T0)
    assert late.plans.current.plan_id == 1 and late.plan_stats()["replans"] == 1


def test_an_input_before_the_start_message_is_kept_for_it(consensus):
    """A controller's input that comes before the start message counts once the start is in.

    ``/deploy/start`` and ``policy_input`` are different topics: a controller's input of
    step 0 may reach the replanner and the monitor before the start does. Dropped, their
    lockstep acknowledgement of step 1 waited for it forever (seen once in a launch); kept, it
    counts once the start is in. An input of an earlier run (stamped before ``t_0``) is not.
    """
    s = consensus
    loop = ReplanLoop(FakeReplanner(s), sync=True)
    mon = MonitorCore(s, {r: f"/{r}/pose" for r in s.robots}, sync=True)
    for core in (loop, mon):
        feed_step(core, s, s.x0, 0, T0)
    loop.poll(T0)
    u0 = np.arange(s.m, dtype=float) / 10
    for core in (loop, mon):
        for i, r in enumerate(s.robots):
            assert core.on_input(r, T0 - 7 * STEP(s), u0[2 * i:2 * i + 2]) is False  # earlier run
            assert core.on_input(r, T0, u0[2 * i:2 * i + 2]) is False     # held, not yet used
        assert not core.inputs.complete_before(1)
        assert core.on_start(T0)
        assert core.inputs.complete_before(1) and core.inputs.prefix() == 1
        np.testing.assert_array_equal(core.inputs.u[0], u0)
        feed_step(core, s, s.x0, 1, T0 + STEP(s))
    loop.poll(T0 + STEP(s))
    assert loop.take_acks() == [T0, T0 + STEP(s)]          # steps 0 and 1: nothing waits
    assert mon.take_acks() == [T0, T0 + STEP(s)]


def test_the_verdict_has_replans_and_plan_latency(consensus):
    s = consensus
    topics = {r: f"/{r}/pose" for r in s.robots}
    m = MonitorCore(s, topics, sync=True, plan_stats=True)
    m.on_start(0)
    for k in range(s.T + 1):
        for i, r in enumerate(s.robots):
            m.on_pose(r, *s.x0[2 * i:2 * i + 2], 0.0, k * STEP(s), k * STEP(s))
            if k < s.T:
                m.on_input(r, k * STEP(s), (0.0, 0.0))
    assert m.verdict is None and m.waiting_for_plan_stats
    m.on_plan_stats(s.robots[0], 3, [0.0, 50.0, 70.0], [0, 25, 47])
    m.on_plan_stats(s.robots[1], 3, [0.0, 50.0, 50.0], [0, 25, 45])
    assert m.verdict is None
    m.give_up_plan_stats()                                     # robot3's never came
    v = m.verdict
    assert v["replans"] == 3 and v["plan_stats_missing"] == [s.robots[2]]
    assert v["plan_latency_ms"] == {"median": 50.0, "max": 70.0}
    # the adoptions after step 0 (the pre-start plan's): 25 -> 47 is the longest, 22 steps
    assert v["plan_gap_max_ms"] == pytest.approx(22 * s.dt * 1e3)
    one = MonitorCore(s, topics, sync=True, plan_stats=True)
    one.on_start(0)
    one.on_plan_stats(s.robots[0], 1, [50.0], [25])
    one.give_up_plan_stats()
    assert one._plan_fields()["plan_gap_max_ms"] is None       # one adoption: no gap
    plain = MonitorCore(s, topics, sync=True)
    assert plain.expect_plan_stats is False


def test_the_barrier_goes_on_without_a_replanner_that_has_gone():
    b = CommandBarrier(["a"], acks=(MONITOR, REPLANNER))
    b.expect(10)
    assert b.offer("a", 10, (0, 0, 0)) == "accepted"
    assert b.offer(MONITOR, 10) == "accepted"
    assert b.drop(REPLANNER) is True and b.missing == []
    b.expect(20)
    assert b.offer("a", 20, (0, 0, 0)) == "accepted"
    assert b.offer(MONITOR, 20) == "complete"
    assert b.drop("nobody") is False


def test_the_plants_draws_are_those_of_evaluates_first_run(consensus):
    s = consensus
    c = Conditions(noise_std=0.2, start_offset=0.05)
    p = PlantCore(s, add_drift=True, noise_std=0.2, rng=evaluation_rng(7),
                  offset_rng=evaluation_offset_rng(7), start_offset=0.05)
    np.testing.assert_array_equal(p.x0, starts(s, c, evaluation_offset_rng(7), 1)[0])
    w = c.noise(evaluation_rng(7), 1, s.T, s.R)[0]
    x = p.x0.copy()
    for k in range(5):
        p.step([(0.1, 0.0, 0.0)] * s.R)
        u = np.tile([0.1, 0.0], s.R)
        x = s.model.integrate(x[None], u[None], w[k][None])[0]
        np.testing.assert_array_equal(p.x, x)

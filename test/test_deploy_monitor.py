"""The online monitor gives ``Task.robustness`` of the trace, step by step and at the end."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.deploy.monitor import InputBook, MonitorCore, OnlineMonitor

MS = 1_000_000


def _random_trace(scenario, seed, scale):
    """A random walk from x0 (the kind of trace a noisy deployment gives), (T+1, n)."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(scale=scale * math.sqrt(scenario.dt), size=(scenario.T, scenario.n))
    return scenario.x0 + np.concatenate([np.zeros((1, scenario.n)), np.cumsum(steps, 0)])


def _check_online(scenario, x):
    mon = OnlineMonitor(scenario)
    rho_psi = scenario.task.psi_robustness(x)
    for k in range(scenario.T + 1):
        assert mon.record(k, x[k]) and not mon.record(k, x[k])
        if k % 17 and k != scenario.T:
            continue
        status = mon.status()
        assert status.shape == (4, len(scenario.subtasks))
        np.testing.assert_allclose(status[0], rho_psi[k], rtol=0, atol=1e-12)
        held = np.concatenate([x[:k + 1], np.repeat(x[k:k + 1], scenario.T - k, axis=0)])
        np.testing.assert_allclose(status[3], scenario.task.subtask_robustness(held), rtol=0,
                                   atol=1e-12)
    return mon


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), scale=st.floats(0.1, 3.0))
def test_final_robustness_is_task_robustness_of_the_trace(navigation, seed, scale):
    x = _random_trace(navigation, seed, scale)
    mon = _check_online(navigation, x)
    v = mon.verdict("runs/x")
    assert v["robustness"] == float(navigation.task.robustness(x))
    assert v["subtask_robustness"] == navigation.task.subtask_robustness(x).tolist()
    assert v["satisfied"] == bool(navigation.task.robustness(x) >= navigation.rho_min)
    assert v["run_dir"] == "runs/x" and v["held_samples"] == 0


@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_final_robustness_on_the_three_robots(consensus, seed):
    x = _random_trace(consensus, seed, 0.5)
    mon = OnlineMonitor(consensus)
    for k in range(consensus.T + 1):
        mon.record(k, x[k])
    np.testing.assert_allclose(mon.rho_psi(), consensus.task.psi_robustness(x), rtol=0,
                               atol=1e-12)
    v = mon.verdict()
    assert v["robustness"] == float(consensus.task.robustness(x))
    assert v["subtask_robustness"] == consensus.task.subtask_robustness(x).tolist()


def test_funnel_rows_are_the_scenarios_funnels(navigation):
    mon = OnlineMonitor(navigation)
    x, _ = navigation.rollout()
    for k in range(0, 120):
        mon.record(k, x[0, k])
    status = mon.status()
    for i, s in enumerate(navigation.subtasks):
        assert status[1, i] == s.funnel.gamma(119 * navigation.dt)
        assert status[2, i] == s.funnel.rho_max


def test_cost_from_the_motion_equals_the_training_cost(nav_run, consensus_run):
    for run_dir, result in (nav_run, consensus_run):
        s = result.scenario
        x, u = result.trajectory
        mon = OnlineMonitor(s)
        for k in range(s.T + 1):
            mon.record(k, x[k])
        np.testing.assert_allclose(mon.inputs(), u, rtol=0, atol=1e-9)
        v = mon.verdict()
        assert v["cost"] == pytest.approx(result.final["cost"], rel=1e-9)
        assert v["robustness"] == result.final["robustness"]        # the same trace: exact


def test_a_missed_sample_takes_the_next_one(navigation):
    x = _random_trace(navigation, 3, 1.0)
    mon = OnlineMonitor(navigation)
    for k in (0, 1, 4, 5):                          # 2 and 3 missed
        mon.record(k, x[k])
    assert mon.held == 2 and mon.step == 5
    np.testing.assert_array_equal(mon.x[2], x[4])
    np.testing.assert_array_equal(mon.x[3], x[4])
    assert mon.record(navigation.T + 7, x[-1])      # past the horizon: the last sample
    assert mon.done and not mon.record(navigation.T + 8, x[-1])


def test_a_robot_never_seen_is_not_satisfied(consensus):
    mon = MonitorCore(consensus, {r: f"/{r}/pose" for r in consensus.robots})
    mon.on_start(0)
    for k in range(consensus.T + 1):
        mon.on_pose("robot1", 2.0, 4.2, 0.0, k * 10 * MS, k * 10 * MS)
        mon.on_pose("robot2", 3.0, 4.2, 0.0, k * 10 * MS, k * 10 * MS)
        mon.on_tick(k * 10 * MS)
    assert mon.verdict is None                      # robot3 holds the sample of step T back
    g = mon.sampler.grace_steps
    assert g == 5                                   # SAMPLE_GRACE, 0.05 s, in steps of 0.01 s
    mon.on_tick((consensus.T + 1 + g) * 10 * MS - 1)
    assert mon.verdict is None                      # until the clock is the grace past it
    mon.on_tick((consensus.T + 1 + g) * 10 * MS)
    v = mon.verdict
    assert v["robustness"] is None and v["satisfied"] is False
    assert v["subtask_robustness"][0] is not None and v["subtask_robustness"][6] is None


def test_lockstep_monitor_samples_the_poses_of_each_step(nav_run):
    run_dir, result = nav_run
    s = result.scenario
    x, u = result.trajectory
    mon = MonitorCore(s, {"robot1": "/robot1/pose"}, sync=True, run_dir=str(run_dir))
    step = 50 * MS
    assert mon.on_pose("robot1", *x[0], 0.0, 0, 0) == []            # before the start: kept
    mon.on_start(0)
    statuses = mon.on_tick(0)                                       # step 0 from it
    assert mon.take_acks() == [0]                                   # nothing before step 0
    for k in range(1, s.T + 1):
        assert mon.on_tick((k + 3) * step) == []                    # the clock alone: no
        statuses += mon.on_pose("robot1", *x[k], 0.0, k * step, k * step)
        assert mon.take_acks() == []                  # the input of step k - 1 is missing
        assert mon.on_input("robot1", (k - 1) * step, u[k - 1])
        assert mon.take_acks() == ([k * step] if k < s.T else [s.T * step])
    assert len(statuses) == s.T + 1
    assert mon.verdict["robustness"] == result.final["robustness"]
    assert mon.verdict["run_dir"] == str(run_dir) and mon.verdict["held_samples"] == 0
    assert mon.verdict["cost"] == pytest.approx(result.final["cost"], rel=1e-12)
    assert mon.verdict["exact"] is True and mon.verdict["held_inputs"] == 0
    assert mon.on_pose("robot1", *x[-1], 0.0, (s.T + 1) * step, 0) == []   # done


def test_a_robot_whose_topic_runs_ahead_does_not_shift_the_others(consensus):
    """Poses of several robots come on several topics, in any order: robot1's pose of step 1
    can come before robot3's pose of step 0 (a monitor that the plant does not wait for, as in
    real time). Step 0 must still be sampled from the poses of step 0.
    """
    step = 10 * MS
    mon = MonitorCore(consensus, {r: "" for r in consensus.robots}, sync=True)
    mon.on_start(0)
    p = {k: np.arange(6.0) + 0.005 * k for k in range(3)}         # the poses of steps 0..2

    def pose(r, k):
        return mon.on_pose(consensus.robots[r], *p[k][2 * r:2 * r + 2], 0.0, k * step, 0)

    assert pose(0, 0) == [] and pose(1, 0) == []
    assert pose(0, 1) == [] and pose(1, 1) == [] and pose(0, 2) == []   # robots 1, 2 ahead
    assert len(pose(2, 0)) == 1                                     # step 0 complete
    np.testing.assert_array_equal(mon.trace.x[0], p[0])
    assert len(pose(2, 1)) == 1
    np.testing.assert_array_equal(mon.trace.x[1], p[1])
    assert mon.held == 0


def test_real_time_monitor_holds_older_poses_and_falls_back_on_the_clock(navigation):
    step = 50 * MS
    mon = MonitorCore(navigation, {"robot1": "/robot1/pose"})
    mon.on_start(0)
    assert len(mon.on_pose("robot1", 3.0, 0.3, 0.0, 0, 10)) == 1    # step 0 by its stamp
    assert mon.on_tick(step + 1) == []                              # step 1 still running
    # a pose stamped in step 3 arrives: steps 1 and 2 repeat the pose of step 0
    assert len(mon.on_pose("robot1", 3.1, 0.3, 0.0, 3 * step + 5, 3 * step + 9)) == 3
    np.testing.assert_array_equal(mon.trace.x[1:3, 0], [3.0, 3.0])
    assert mon.trace.x[3, 0] == 3.1 and mon.held == 2
    # the poses stop: the clock moves the trace on once it is the grace (one step of 0.05 s)
    # past a step's end, repeating the last pose
    assert mon.sampler.grace_steps == 1
    assert len(mon.on_tick(6 * step)) == 1 and mon.trace.step == 4 and mon.held == 3
    assert len(mon.on_tick(7 * step)) == 1 and mon.trace.step == 5 and mon.held == 4


def test_a_pose_late_by_less_than_the_grace_is_taken_not_held(consensus):
    """Real time: a step's sample waits ``SAMPLE_GRACE`` past its end for a missing pose."""
    def run(grace):
        mon = MonitorCore(consensus, {r: f"/{r}/pose" for r in consensus.robots},
                          sample_grace=grace)
        mon.on_start(0)
        for k, robots in ((0, consensus.robots), (1, ("robot1", "robot2"))):
            for r in robots:
                mon.on_pose(r, 1.0 + 0.01 * k, 2.0, 0.0, k * 10 * MS, k * 10 * MS + 1)
        mon.on_tick(22 * MS)                            # 2 ms into step 2
        # robot3's pose of step 1 comes 14 ms after that step's end
        mon.on_pose("robot3", 1.01, 2.0, 0.0, 10 * MS, 24 * MS)
        return mon
    held = run(0.0)                                 # the clock had left step 1: held
    assert held.trace.step == 1 and held.held == 1 and held.trace.x[1, 4] == 1.0
    late = run(0.05)                                # 0.05 s of grace: its own pose
    assert late.trace.step == 1 and late.held == 0 and late.trace.x[1, 4] == 1.01
    with pytest.raises(ValueError, match="grace"):
        MonitorCore(consensus, {r: f"/{r}/pose" for r in consensus.robots}, sample_grace=-1.0)


def test_monitor_of_unicycles_uses_the_look_ahead_point(navigation):
    mon = MonitorCore(navigation, {"robot1": "/robot1/pose"}, look_ahead=0.1)
    mon.on_start(1)
    assert len(mon.on_pose("robot1", 1.0, 2.0, math.pi / 2, 1, 1)) == 1
    np.testing.assert_allclose(mon.trace.x[0], [1.0, 2.1], atol=1e-15)
    with pytest.raises(ValueError):
        MonitorCore(navigation, {}, look_ahead=-0.1)


def test_input_book_prefix_repeats_and_holds(navigation):
    book = InputBook(navigation)
    T = navigation.T
    assert book.complete_before(0) and not book.complete_before(1)
    assert book.record(0, 0, [1.0, 2.0]) and not book.record(0, 0, [9.0, 9.0])  # the first
    assert not book.record(0, -1, [0, 0]) and not book.record(0, T, [0, 0])
    assert book.record(0, 2, [3.0, 4.0])
    assert book.complete_before(1) and not book.complete_before(3)
    u, n = book.held()
    assert n == T - 2
    np.testing.assert_array_equal(u[:4], [[1, 2], [1, 2], [3, 4], [3, 4]])   # held forward
    assert book.record(0, 1, [5.0, 6.0]) and book.complete_before(3)


def test_real_time_verdict_is_not_exact_and_holds_missing_inputs(nav_run):
    run_dir, result = nav_run
    s = result.scenario
    x, u = result.trajectory
    step = 50 * MS
    mon = MonitorCore(s, {"robot1": "/robot1/pose"})
    mon.on_start(0)
    for k in range(s.T + 1):
        mon.on_pose("robot1", *x[k], 0.0, k * step, k * step + 1)
        if k < s.T and k != 7:                                     # the input of step 7: lost
            mon.on_input("robot1", k * step, u[k])
    v = mon.verdict
    assert v["held_samples"] == 0 and v["held_inputs"] == 1 and v["exact"] is False
    u_held = u.copy()
    u_held[7] = u[6]
    assert v["cost"] == pytest.approx(float(s.cost(x, u_held)), rel=1e-12)
    assert mon.take_acks() == []                                   # nobody waits in real time
    # the motion instead of the commands
    mon = MonitorCore(s, {"robot1": "/robot1/pose"}, sync=True, cost_from="motion")
    mon.on_start(0)
    for k in range(s.T + 1):
        mon.on_pose("robot1", *x[k], 0.0, k * step, k * step)
    assert mon.verdict["cost"] == pytest.approx(result.final["cost"], rel=1e-9)
    assert mon.verdict["cost_from"] == "motion" and mon.verdict["exact"] is True
    with pytest.raises(ValueError, match="cost_from"):
        MonitorCore(s, {}, cost_from="poses")

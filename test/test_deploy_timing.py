"""Start, step and horizon timing (off by one at t = 0 and at T), stale poses, lockstep steps.

The clock is injected (integer nanoseconds), so nothing here sleeps.
"""

import numpy as np
import pytest

from stl_pi2_ros.deploy.controller import CommandSettings, ControllerCore
from stl_pi2_ros.deploy.policy import DeployPolicy
from stl_pi2_ros.deploy.run import load_run
from stl_pi2_ros.deploy.timing import PoseBook, StaleWatch, StepClock, seconds_to_ns

MS = 1_000_000
T0 = 5_000 * MS                                   # the shared start, 5 s on the node's clock


# ----- the step clock ------------------------------------------------------------------------
def test_steps_start_at_t0_and_end_at_the_horizon():
    c = StepClock(0.05, 200)
    assert c.step_ns == 50 * MS
    assert c.step_at(T0) is None and not c.started
    assert c.start(T0) and not c.start(T0)        # a repeated start message changes nothing
    assert c.step_at(T0 - 1) is None              # not before t0
    assert c.step_at(T0) == 0                     # step 0 at t0 exactly
    assert c.step_at(T0 + 50 * MS - 1) == 0
    assert c.step_at(T0 + 50 * MS) == 1
    assert c.step_at(T0 + 199 * 50 * MS) == 199 and c.drives(199)       # the last step
    assert c.step_at(T0 + 200 * 50 * MS) == 200 and not c.drives(200)   # the horizon: zero
    assert not c.drives(-1)
    assert c.stamp_ns(0) == T0 and c.stamp_ns(199) == T0 + 199 * 50 * MS


def test_each_step_is_handed_out_once_and_skipped_steps_are_not_revisited():
    c = StepClock(0.01, 1000)
    c.start(0)
    assert c.next_due(0) == 0 and c.next_due(0) is None
    assert c.next_due(3) == 3 and c.next_due(2) is None and c.next_due(None) is None
    assert c.start(7) and c.next_due(0) == 0       # a new start restarts from step 0


def test_integer_step_stamps_do_not_drift():
    c = StepClock(0.01, 1000)
    c.start(0)
    assert all(c.step_of_stamp(c.stamp_ns(k)) == k for k in range(1001))
    assert c.stamp_ns(1000) == 10 * 10 ** 9


# ----- the controller's timing ---------------------------------------------------------------
def _core(run, robot="robot1", **kw):
    topics = {r: f"/{r}/pose" for r in run.scenario.robots}
    return ControllerCore(run, robot, CommandSettings(), add_drift=kw.get("add_drift", False),
                          pose_timeout=kw.get("timeout", 0.5), topics=topics,
                          sync=kw.get("sync", False))


def test_controller_commands_from_step_0_to_T_minus_1_then_zero(nav_run):
    run = load_run(nav_run[0])
    x, u = nav_run[1].trajectory
    T, step = run.scenario.T, 50 * MS
    core = _core(run, timeout=1e6)
    core.on_pose("robot1", *x[0], 0.0, T0, T0)
    assert core.on_tick(T0) is None                # not started: nothing at all
    core.on_start(T0)
    first = core.on_tick(T0)
    assert (first.step, first.stamp_ns, first.mode) == (0, T0, "drive")
    np.testing.assert_array_equal(first.u, u[0])
    assert core.on_tick(T0 + step - 1) is None     # still step 0: sent once
    core.on_pose("robot1", *x[T - 1], 0.0, T0 + (T - 1) * step, T0 + (T - 1) * step)
    last = core.on_tick(T0 + (T - 1) * step)
    assert (last.step, last.mode) == (T - 1, "drive")
    np.testing.assert_array_equal(last.u, u[T - 1])
    end = core.on_tick(T0 + T * step)
    assert (end.step, end.mode, end.linear_x, end.linear_y, end.angular_z) == \
        (T, "horizon", 0.0, 0.0, 0.0)
    later = core.on_tick(T0 + (T + 40) * step)     # and zero for ever after
    assert later.mode == "horizon" and not np.any(later.u)


# ----- stale poses ---------------------------------------------------------------------------
def test_pose_book_ages_and_timeouts():
    book = PoseBook(["a", "b"], {"a": "/a/pose", "b": "/b/odom"}, 0.5)
    assert book.stale(["a", "b"], 0) == ["a", "b"]           # none yet
    assert "no pose yet" in book.describe("b", 0) and "/b/odom" in book.describe("b", 0)
    book.update("a", 1.0, 2.0, 0.0, 100 * MS, 100 * MS)
    assert book.stale(["a"], 600 * MS) == []                 # exactly the timeout: fresh
    assert book.stale(["a"], 600 * MS + 1) == ["a"]          # one nanosecond more: stale
    assert "0.5 s old" in book.describe("a", 600 * MS)
    assert not book.update("a", 9.0, 9.0, 0.0, 50 * MS, 700 * MS)   # out of order: ignored
    assert book.poses["a"].x == 1.0 and book.out_of_order["a"] == 1
    book.update("b", 0.0, 0.0, 0.0, 0, 300 * MS)              # no stamp: the time of receipt
    assert book.poses["b"].stamp_ns == 300 * MS
    book.update("b", 0.0, 0.0, 0.0, 900 * MS, 400 * MS)       # stamped ahead of our clock
    assert book.age_ns("b", 400 * MS) == 0
    with pytest.raises(ValueError):
        book.set_timeout(0.0)


def test_stale_watch_reports_changes_only():
    w = StaleWatch()
    assert w.observe(["a"]) == (["a"], [])
    assert w.observe(["a"]) == ([], [])
    assert w.observe(["a", "b"]) == (["b"], [])
    assert w.observe([]) == ([], ["a", "b"])


def test_a_stale_pose_stops_the_robot_and_a_fresh_one_resumes(consensus_run):
    run = load_run(consensus_run[0])
    x, u = consensus_run[1].trajectory
    step = 10 * MS
    core = _core(run, "robot1", timeout=0.05)
    core.on_start(0)

    def poses(k, robots=("robot1", "robot2", "robot3")):
        for i, r in enumerate(run.scenario.robots):
            if r in robots:
                core.on_pose(r, x[k, 2 * i], x[k, 2 * i + 1], 0.0, k * step, k * step)

    poses(0)
    assert core.on_tick(0).mode == "drive"
    for k in range(1, 6):                           # robot3's pose stops after step 0
        poses(k, robots=("robot1", "robot2"))
        cmd = core.on_tick(k * step)
        assert cmd.mode == "drive"                  # 50 ms old at step 5: not yet stale
    poses(6, robots=("robot1", "robot2"))
    cmd = core.on_tick(6 * step)                    # 60 ms > 50 ms: stop, and say who
    assert cmd.mode == "stale" and cmd.newly_stale == ["robot3"]
    assert (cmd.linear_x, cmd.linear_y, cmd.angular_z) == (0.0, 0.0, 0.0)
    poses(7, robots=("robot1", "robot2"))
    cmd = core.on_tick(7 * step)
    assert cmd.mode == "stale" and cmd.newly_stale == []    # warned once
    poses(8)
    cmd = core.on_tick(8 * step)                    # fresh again: resumes with step 8
    assert cmd.mode == "drive" and cmd.fresh_again == ["robot3"]
    np.testing.assert_array_equal(cmd.u, u[8, 0:2])


def test_a_robot_not_needed_does_not_stop_the_controller(nav_run):
    run = load_run(nav_run[0])
    core = _core(run)
    core.on_start(0)
    core.on_pose("robot1", 3.0, 0.3, 0.0, 0, 0)
    assert core.needed == ("robot1",) and core.on_tick(0).mode == "drive"
    assert core.on_pose("robot9", 0.0, 0.0, 0.0, 0, 0) is None   # not a robot of the run


# ----- lockstep ------------------------------------------------------------------------------
def test_in_lockstep_a_step_is_due_when_every_needed_pose_of_it_is_in(consensus_run):
    run = load_run(consensus_run[0])
    x, u = consensus_run[1].trajectory
    step = 10 * MS
    core = _core(run, "robot2", sync=True, timeout=1.0)
    assert core.on_pose("robot1", *x[0, 0:2], 0.0, 0, 0) is None      # not started
    core.on_start(0)
    assert core.on_tick(0) is None                 # poses of robot2, robot3 missing
    assert core.on_pose("robot2", *x[0, 2:4], 0.0, 0, 0) is None
    cmd = core.on_pose("robot3", *x[0, 4:6], 0.0, 0, 0)              # the last one: step 0
    assert (cmd.step, cmd.stamp_ns, cmd.mode) == (0, 0, "drive")
    np.testing.assert_array_equal(cmd.u, u[0, 2:4])
    # the clock runs ahead of the poses: nothing is due until the poses of step 1 are in
    assert core.on_tick(5 * step) is None
    for i, r in enumerate(("robot3", "robot1")):
        j = 2 if r == "robot3" else 0
        assert core.on_pose(r, *x[1, 2 * j:2 * j + 2], 0.0, step, 5 * step) is None
    cmd = core.on_pose("robot2", *x[1, 2:4], 0.0, step, 5 * step)
    assert cmd.step == 1 and cmd.stamp_ns == step
    np.testing.assert_array_equal(cmd.u, DeployPolicy(run, 1, add_drift=False).command(x[1], 1))


def test_seconds_to_ns():
    assert seconds_to_ns(0.01) == 10 * MS and seconds_to_ns(0.05) == 50 * MS

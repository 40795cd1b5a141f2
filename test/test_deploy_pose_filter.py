"""The pose filter: every rule, its order, its counts, its warnings, and that a rejected pose
moves nothing (no reference, no stale-pose timer) in the controller and the monitor.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.deploy.controller import CommandSettings, ControllerCore
from stl_pi2_ros.deploy.monitor import MonitorCore
from stl_pi2_ros.deploy.pose_filter import REASONS, PoseFilter
from stl_pi2_ros.deploy.run import load_run

MS = 1_000_000
S = 1_000_000_000


def flt(**kw):
    return PoseFilter(["a", "b"], **kw)


def test_a_clean_pose_passes_and_becomes_the_reference():
    f = flt()
    assert f.check("a", 1.0, 2.0, 0.3, 5 * S, "world", 5 * S) is None
    assert f.accepted == {"a": 1, "b": 0}
    assert f.totals() == {k: 0 for k in REASONS}


@pytest.mark.parametrize("bad", [(math.nan, 0, 0), (0, math.inf, 0), (0, 0, -math.inf),
                                 (math.inf, math.nan, 0)])
def test_non_finite(bad):
    f = flt()
    r = f.check("a", *bad, S, "world", S)
    assert r.reason == "non_finite" and r.first and r.robot == "a"


@pytest.mark.parametrize("frame", ["map", "", "World", "/world", "odom"])
def test_another_frame(frame):
    r = flt().check("a", 0, 0, 0, S, frame, S)
    assert r.reason == "frame" and repr(frame) in r.message and "'world'" in r.message


def test_the_world_frame_is_a_parameter():
    f = flt(world_frame="map")
    assert f.check("a", 0, 0, 0, S, "map", S) is None
    assert f.check("a", 0, 0, 0, S, "world", S).reason == "frame"
    with pytest.raises(ValueError, match="world_frame"):
        flt(world_frame="")


def test_future_stamps_beyond_the_tolerance():
    f = flt(future_tolerance=0.5)
    now = 100 * S
    assert f.check("a", 0, 0, 0, now + 500 * MS, "world", now) is None     # at the tolerance
    r = f.check("b", 0, 0, 0, now + 500 * MS + 1, "world", now)
    assert r.reason == "future"
    assert f.check("b", 0, 0, 0, now + 10 * S, "world", now).reason == "future"
    assert f.check("b", 0, 0, 0, now - 10 * S, "world", now) is None       # old: not this rule


def test_an_unstamped_pose_is_taken_at_receipt():
    f = flt(future_tolerance=0.0)
    assert f.check("a", 0, 0, 0, 0, "world", 7 * S) is None
    # 1 m after 1 s of receipt time at 1 m/s, + 0.1 m tolerance: accepted
    assert f.check("a", 1.05, 0, 0, 0, "world", 8 * S) is None
    assert f.check("a", 2.5, 0, 0, 0, "world", 9 * S).reason == "jump"


def test_a_jump_faster_than_the_robot_can_move():
    f = flt(max_linear=1.0, jump_tolerance=0.1)
    assert f.check("a", 0.0, 0.0, 0, S, "world", S) is None          # the first: no reference
    assert f.check("a", 0.2, 0.0, 0, S + 100 * MS, "world", S) is None   # 0.2 <= 0.1 + 0.1
    r = f.check("a", 99.0, 0.0, 0, S + 110 * MS, "world", S)
    assert r.reason == "jump" and "99" not in r.robot
    # the rejected pose did not move the reference: a pose near the last good one passes
    assert f.check("a", 0.21, 0.0, 0, S + 120 * MS, "world", S) is None


def test_rules_are_checked_in_order():
    f = flt()
    f.check("a", 0, 0, 0, S, "world", S)
    assert f.check("a", math.nan, 0, 0, 99 * S, "map", S).reason == "non_finite"
    assert f.check("a", 50, 0, 0, 99 * S, "map", S).reason == "frame"
    assert f.check("a", 50, 0, 0, 99 * S, "world", S).reason == "future"
    assert f.check("a", 50, 0, 0, S, "world", S).reason == "jump"


def test_counts_per_robot_and_reason_and_one_warning_each():
    f = flt()
    firsts = []
    for robot in ("a", "b"):
        for _ in range(3):
            for args in ((math.nan, 0, 0, S, "world"), (0, 0, 0, S, "map"),
                         (0, 0, 0, 99 * S, "world")):
                r = f.check(robot, *args, S)
                firsts.append((robot, r.reason, r.first))
    assert f.counts == {r: {"non_finite": 3, "frame": 3, "future": 3, "jump": 0}
                        for r in ("a", "b")}
    assert f.totals() == {"non_finite": 6, "frame": 6, "future": 6, "jump": 0}
    assert sorted((r, k) for r, k, first in firsts if first) == sorted(
        (r, k) for r in ("a", "b") for k in ("non_finite", "frame", "future"))


def test_an_unknown_robot_is_not_counted():
    f = flt()
    assert f.check("zz", math.nan, 0, 0, S, "map", S) is None
    assert f.totals() == {k: 0 for k in REASONS}


@pytest.mark.parametrize("kw", [{"max_linear": 0.0}, {"max_linear": math.inf},
                                {"jump_tolerance": -1.0}, {"future_tolerance": math.nan}])
def test_settings_are_checked(kw):
    with pytest.raises(ValueError, match=list(kw)[0]):
        flt(**kw)


def _reference_jump(last, p, v_max, delta):
    """The jump rule written out: distance against speed times elapsed time plus tolerance."""
    (x0, y0, t0), (x1, y1, t1) = last, p
    elapsed = max(t1 - t0, 0) / 1e9
    return math.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2) > v_max * elapsed + delta


#: micrometres: squares that neither underflow nor lose the comparison in the reference
coord = st.floats(-50, 50, allow_nan=False).map(lambda v: round(v, 6))


@settings(max_examples=300, deadline=None)
@given(x0=coord, y0=coord, x1=coord, y1=coord, t0=st.integers(0, 10 * S),
       dt=st.integers(-S, 2 * S), v_max=st.floats(0.01, 10), delta=st.floats(0, 1))
def test_the_jump_rule_against_its_reference(x0, y0, x1, y1, t0, dt, v_max, delta):
    f = PoseFilter(["a"], max_linear=v_max, jump_tolerance=delta, future_tolerance=1e6)
    assert f.check("a", x0, y0, 0, t0 + 1, "world", t0 + 1) is None
    t1 = t0 + 1 + dt
    r = f.check("a", x1, y1, 0, max(t1, 1), "world", t0 + 1)
    expect = _reference_jump((x0, y0, t0 + 1), (x1, y1, max(t1, 1)), v_max, delta)
    assert (r is not None and r.reason == "jump") == expect


@settings(max_examples=100, deadline=None)
@given(v=st.floats(0.0, 1.0), heading=st.floats(-math.pi, math.pi),
       steps=st.integers(1, 50), dt_ms=st.integers(1, 200))
def test_a_robot_moving_within_its_speed_is_never_rejected(v, heading, steps, dt_ms):
    f = PoseFilter(["a"], max_linear=1.0, jump_tolerance=1e-9)      # rounding only
    for k in range(steps + 1):
        t = k * dt_ms * MS + 1
        d = v * k * dt_ms / 1000.0
        assert f.check("a", d * math.cos(heading), d * math.sin(heading), 0, t, "world",
                       t) is None


# ----- in the controller and the monitor ---------------------------------------------------
def test_the_controller_drops_rejected_poses_and_they_keep_the_stale_timer(consensus_run):
    run = load_run(consensus_run[0])
    s = run.scenario
    core = ControllerCore(run, "robot1", CommandSettings(), add_drift=True, pose_timeout=0.5,
                          topics={r: f"/{r}/pose" for r in s.robots}, sync=False)
    core.on_start(0)
    for i, r in enumerate(s.robots):
        assert core.on_pose(r, *s.x0[2 * i:2 * i + 2], 0.0, 0, 0) is None
    assert core.on_tick(1).mode == "drive"
    # robot2: 0.6 s of bad poses only; the good pose of t = 0 ages and goes stale
    bad = [(math.nan, 0.0, 0.0, None, "world"), (2.0, 0.8, 0.0, None, "map"),
           (2.0, 0.8, 0.0, 10 * S, "world"), (99.0, 0.8, 0.0, None, "world")]
    for j in range(12):
        now = (j + 1) * 50 * MS
        x, y, yaw, stamp, frame = bad[j % 4]
        for i in (0, 2):                                            # the others: fresh
            core.on_pose(s.robots[i], *s.x0[2 * i:2 * i + 2], 0.0, now, now)
        assert core.on_pose("robot2", x, y, yaw, now + stamp if stamp else now, now,
                            frame) is None
    assert core.poses.poses["robot2"].stamp_ns == 0                # never replaced
    cmd = core.on_tick(600 * MS + 1)
    assert cmd.mode == "stale" and cmd.newly_stale == ["robot2"]
    rej = core.take_rejections()
    assert len(rej) == 12 and sum(r.first for r in rej) == 4
    assert core.filter.counts["robot2"] == {"non_finite": 3, "frame": 3, "future": 3, "jump": 3}
    assert core.take_rejections() == []


def test_the_monitor_drops_rejected_poses_and_says_so_in_the_verdict(nav_run):
    run_dir, result = nav_run
    s = result.scenario
    x, u = result.trajectory
    step = 50 * MS
    mon = MonitorCore(s, {"robot1": "/robot1/pose"}, sync=True)
    mon.on_start(0)
    for k in range(s.T + 1):
        mon.on_pose("robot1", *x[k], 0.0, k * step, k * step)                  # the true one
        mon.on_pose("robot1", 99.0, x[k, 1], 0.0, k * step, k * step)          # jump
        mon.on_pose("robot1", *x[k], 0.0, k * step, k * step, "map")           # frame
        mon.on_pose("robot1", *x[k], 0.0, k * step + 10 * S, k * step)         # future
        mon.on_pose("robot1", math.nan, x[k, 1], 0.0, k * step, k * step)      # non-finite
        if k < s.T:
            mon.on_input("robot1", k * step, u[k])
    v = mon.verdict
    np.testing.assert_array_equal(mon.trace.x, x)
    assert v["robustness"] == result.final["robustness"] and v["exact"] is True
    # the bad poses of step T come after the verdict, which counts what came before it
    assert v["rejected_poses"] == {k: s.T for k in REASONS}

"""The deploy-mode command equals the training rollout's; the drift; the poses a robot needs;
the unicycle look-ahead transformation against a plain numpy reference.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros import Scenario
from stl_pi2_ros.deploy.controller import CommandSettings, ControllerCore
from stl_pi2_ros.deploy.policy import DeployPolicy, needed_robots
from stl_pi2_ros.deploy.run import load_run
from stl_pi2_ros.deploy.unicycle import (
    axle_of_point,
    body_to_world,
    look_ahead_point,
    quaternion_of_yaw,
    unicycle_command,
    unicycle_step,
    world_to_body,
    yaw_of_quaternion,
)
from stl_pi2_ros.errors import ConfigError


# ----- holonomic: the training command, to the bit -------------------------------------------
def test_command_equals_the_training_rollout_along_the_learned_trajectory(consensus_run):
    run_dir, result = consensus_run
    run = load_run(run_dir)
    x, u = result.trajectory                       # the learned policy's noise-free rollout
    for r in range(run.scenario.R):
        policy = DeployPolicy(run, r, add_drift=False)
        got = np.array([policy.command(x[t], t) for t in range(run.scenario.T)])
        np.testing.assert_array_equal(got, u[:, 2 * r:2 * r + 2])


def test_command_does_not_depend_on_robots_it_does_not_need(nav_run, config_dir):
    # robot 3 of this scenario appears only in its own subtask
    s = _three_robots(graph="none")
    from stl_pi2_ros.deploy.run import DeployedRun
    rng = np.random.default_rng(1)
    theta = rng.normal(scale=0.01, size=(s.T, s.m))
    run = DeployedRun(run_dir=None, scenario=s, law=s.base_law, theta=theta,
                      kff=np.cumsum(theta, axis=0), iteration=0, summary={})
    policy = DeployPolicy(run, 2, add_drift=False)
    assert policy.needed == (2,)
    for t in (0, 5, s.T - 1):
        x = rng.normal(size=s.n)
        garbage = x.copy()
        garbage[:4] = rng.normal(scale=1e3, size=4)
        assert np.array_equal(policy.command(x, t), policy.command(garbage, t))
        assert np.array_equal(policy.command(x, t), policy.command(
            policy.state({2: x[4:6]}), t))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), t=st.integers(0, 999))
def test_command_equals_model_commands_at_random_states(consensus_run, seed, t):
    run = load_run(consensus_run[0])
    s = run.scenario
    x = s.x0 + np.random.default_rng(seed).normal(scale=1.0, size=s.n)
    full = s.model.commands(x[None], t, run.kff[t][None], run.law.code, run.law.gain)[0]
    for r in range(s.R):
        got = DeployPolicy(run, r, add_drift=False).command(x, t)
        np.testing.assert_array_equal(got, full[2 * r:2 * r + 2])


def test_no_command_outside_the_horizon(nav_run):
    run = load_run(nav_run[0])
    x, u = nav_run[1].trajectory
    policy = DeployPolicy(run, 0, add_drift=True)
    T = run.scenario.T
    np.testing.assert_array_equal(policy.velocity(x[T - 1], T - 1), u[T - 1])   # last step
    assert not np.any(policy.velocity(x[T], T)) and not np.any(policy.velocity(x[0], -1))


# ----- the drift -----------------------------------------------------------------------------
def test_drift_is_the_consensus_coupling_of_the_neighbours(consensus_run):
    run = load_run(consensus_run[0])
    s = run.scenario                              # complete graph, c = 0.1
    x, _ = consensus_run[1].trajectory
    p = x[123].reshape(s.R, 2)
    for r in range(s.R):
        drifting = DeployPolicy(run, r, add_drift=True)
        plain = DeployPolicy(run, r, add_drift=False)
        f = -s.coupling * sum(p[r] - p[j] for j in range(s.R) if j != r)
        np.testing.assert_allclose(drifting.drift(x[123]), f, rtol=0, atol=1e-15)
        np.testing.assert_allclose(drifting.velocity(x[123], 123),
                                   f + plain.velocity(x[123], 123), rtol=0, atol=1e-15)


def test_moving_with_drift_plus_command_is_the_training_dynamics(consensus_run):
    """A robot that moves with the velocity it is sent, sent f_i + u_i, follows the rollout."""
    run = load_run(consensus_run[0])
    s = run.scenario
    x_ref, _ = consensus_run[1].trajectory
    policies = [DeployPolicy(run, r, add_drift=True) for r in range(s.R)]
    x = s.x0.copy()
    for t in range(s.T):
        v = np.concatenate([p.velocity(x, t) for p in policies])
        x = x + s.dt * v
    assert np.abs(x - x_ref[-1]).max() < 1e-9


def _three_robots(graph):
    """Robot 1 and 2 share a pair subtask, robot 3 has its own goal."""
    point = {"type": "point", "op": "within", "radius": 0.1}
    d = {
        "name": "three", "dt": 0.1, "horizon": 1.0, "robots": ["a", "b", "c"],
        "initial_state": [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
        "dynamics": {"coupling": 0.1, "graph": graph}, "rho_min": 0.0,
        "task": [
            {"temporal": "F[0,1]", "psi": [{**point, "robot": 1, "center": [0.0, 1.0]}],
             "funnel": {"rho_max": 0.1, "gamma_0": -2.0, "gamma_inf": 0.0},
             "transform": {"beta": 1.0, "B": 6.0, "xi_c": 0.5}},
            {"temporal": "G[0,1]", "psi": [{"type": "pair", "robots": [1, 2], "op": "at_most",
                                            "distance": 2.0}],
             "funnel": {"rho_max": 0.5, "gamma_0": -2.0, "gamma_inf": 0.0},
             "transform": {"beta": 1.0, "B": 6.0, "xi_c": 0.5}},
            {"temporal": "F[0,1]", "psi": [{**point, "robot": 3, "center": [2.0, 1.0]}],
             "funnel": {"rho_max": 0.1, "gamma_0": -2.0, "gamma_inf": 0.0},
             "transform": {"beta": 1.0, "B": 6.0, "xi_c": 0.5}},
        ],
        "cost": {"name": "energy"},
    }
    return Scenario.from_dict(d)


@pytest.mark.parametrize("graph, add_drift, expected", [
    ("none", False, [(0, 1), (0, 1), (2,)]),
    ("none", True, [(0, 1), (0, 1), (2,)]),
    ("complete", False, [(0, 1), (0, 1), (2,)]),
    ("complete", True, [(0, 1, 2), (0, 1, 2), (0, 1, 2)]),
    ([[2, 3]], True, [(0, 1), (0, 1, 2), (1, 2)]),
])
def test_needed_robots_follow_the_predicates_and_the_graph(graph, add_drift, expected):
    s = _three_robots(graph)
    assert [needed_robots(s, r, add_drift=add_drift) for r in range(3)] == expected


def test_centroid_subtasks_make_every_robot_needed(consensus):
    assert [needed_robots(consensus, r, add_drift=False) for r in range(3)] == [(0, 1, 2)] * 3


# ----- unicycle ------------------------------------------------------------------------------
def _reference_unicycle(u, yaw, l):
    """Solve p' = J(yaw) (v, w) = u with numpy (the look-ahead point's kinematics)."""
    J = np.array([[math.cos(yaw), -l * math.sin(yaw)], [math.sin(yaw), l * math.cos(yaw)]])
    return np.linalg.solve(J, np.asarray(u, dtype=float)), J


@settings(max_examples=200, deadline=None)
@given(ux=st.floats(-2, 2), uy=st.floats(-2, 2), yaw=st.floats(-7, 7),
       l=st.floats(0.02, 1.0), v_max=st.floats(0.1, 3.0), w_max=st.floats(0.1, 10.0))
def test_unicycle_command_against_the_numpy_reference(ux, uy, yaw, l, v_max, w_max):
    ref, J = _reference_unicycle((ux, uy), yaw, l)
    v, w = unicycle_command((ux, uy), yaw, l, v_max, w_max)
    assert abs(v) <= v_max * (1 + 1e-12) and abs(w) <= w_max * (1 + 1e-12)
    # one common factor s in (0, 1]: the point moves in the commanded direction, s u
    i = int(np.argmax(np.abs(ref)))
    # (a command within rounding of zero is not limited: its ratio to the reference is noise)
    scale = 1.0 if abs(ref[i]) < 1e-9 else float((v, w)[i] / ref[i])
    # the reference is numpy's solve, so the ratio carries its rounding (cond(J) eps, up to
    # ~1e-11 for a short look-ahead); 1e-9 is the tolerance of the comparisons below
    assert 0 < scale <= 1 + 1e-9
    np.testing.assert_allclose([v, w], scale * ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(J @ [v, w], scale * np.array([ux, uy]), rtol=1e-9, atol=1e-12)
    if scale < 1 - 1e-9:                           # slowed down only by an active limit
        assert (math.isclose(abs(v), v_max, rel_tol=1e-9)
                or math.isclose(abs(w), w_max, rel_tol=1e-9))
    else:
        np.testing.assert_allclose([v, w], ref, rtol=1e-9, atol=1e-12)


def test_the_look_ahead_point_moves_with_the_command():
    """One small unicycle step moves p by dt u (to first order): the transformation's point."""
    u, yaw, l, dt = np.array([0.3, -0.7]), 0.4, 0.2, 1e-6
    v, w = unicycle_command(u, yaw, l, 10.0, 100.0)
    q = axle_of_point([1.0, 2.0], yaw, l)
    np.testing.assert_allclose(look_ahead_point(q[0], q[1], yaw, l), [1.0, 2.0], atol=1e-15)
    x, y, yaw1 = unicycle_step(q[0], q[1], yaw, v, w, dt)
    p1 = look_ahead_point(x, y, yaw1, l)
    np.testing.assert_allclose((p1 - [1.0, 2.0]) / dt, u, atol=1e-5)


@pytest.mark.parametrize("yaw", [0.0, 0.3, -2.0, math.pi])
def test_frames_and_quaternions(yaw):
    assert yaw_of_quaternion(*quaternion_of_yaw(yaw)) == pytest.approx(math.atan2(
        math.sin(yaw), math.cos(yaw)), abs=1e-12)
    bx, by = world_to_body(0.3, -0.4, yaw)
    np.testing.assert_allclose(body_to_world(bx, by, yaw), (0.3, -0.4), atol=1e-15)
    np.testing.assert_allclose((bx, by), (math.cos(yaw) * 0.3 - math.sin(yaw) * 0.4,
                                          -math.sin(yaw) * 0.3 - math.cos(yaw) * 0.4),
                               atol=1e-15)
    assert world_to_body(0.3, -0.4, 0.0) == (0.3, -0.4)           # heading 0: exact


def _core(run, robot, **kw):
    settings_kw = {k: kw.pop(k) for k in list(kw) if k in CommandSettings.__dataclass_fields__}
    topics = {r: f"/{r}/pose" for r in run.scenario.robots}
    return ControllerCore(run, robot, CommandSettings(**settings_kw),
                          add_drift=kw.pop("add_drift", False),
                          pose_timeout=kw.pop("timeout", 0.5),
                          topics=topics, sync=kw.pop("sync", False))


def test_unicycle_controller_sends_the_transformation_of_the_point_command(nav_run):
    run = load_run(nav_run[0])
    l, yaw = 0.1, 2.0
    core = _core(run, "robot1", cmd_mode="unicycle", look_ahead=l, max_linear=1.0,
                 max_angular=4.0)
    core.on_start(0)
    axle = np.array([2.9, 0.5])
    core.on_pose("robot1", axle[0], axle[1], yaw, 0, 0)
    cmd = core.on_tick(0)
    p = look_ahead_point(axle[0], axle[1], yaw, l)
    u = DeployPolicy(run, 0, add_drift=False).command(p, 0)       # the point is the state
    np.testing.assert_array_equal(cmd.u, u)
    ref, _ = _reference_unicycle(u, yaw, l)
    scale = min(1.0, 1.0 / abs(ref[0]), 4.0 / abs(ref[1]))
    np.testing.assert_allclose([cmd.linear_x, cmd.angular_z], scale * ref, rtol=1e-12)
    assert cmd.linear_y == 0.0 and cmd.mode == "drive"
    # the input it realises: the point moves with scale * u (u itself when unsaturated)
    np.testing.assert_allclose(cmd.input, scale * u, rtol=0, atol=1e-12)


def test_the_input_of_a_command_excludes_the_drift(consensus_run):
    run = load_run(consensus_run[0])
    s = run.scenario
    for cmd_mode, extra in (("holonomic", {}), ("unicycle", {"look_ahead": 0.1,
                                                             "max_linear": 50.0,
                                                             "max_angular": 500.0})):
        core = _core(run, "robot2", cmd_mode=cmd_mode, add_drift=True, **extra)
        core.on_start(0)
        for i, r in enumerate(s.robots):
            core.on_pose(r, *s.x0[2 * i:2 * i + 2], 0.0, 0, 0)
        cmd = core.on_tick(0)
        pol = DeployPolicy(run, 1, add_drift=True)
        off = core.settings.task_offset
        x = pol.state({i: look_ahead_point(*s.x0[2 * i:2 * i + 2], 0.0, off)
                       for i in range(s.R)})
        u = pol.command(x, 0)
        assert np.abs(pol.drift(x)).max() > 1e-3                   # there is a drift
        np.testing.assert_allclose(cmd.u, pol.drift(x) + u, atol=1e-15)
        np.testing.assert_allclose(cmd.input, u, atol=1e-12)       # limits far: unscaled


def test_holonomic_controller_sends_body_or_world_frame(nav_run):
    run = load_run(nav_run[0])
    cmds = {}
    for frame in ("body", "world"):
        core = _core(run, "robot1", cmd_frame=frame)
        core.on_start(0)
        core.on_pose("robot1", 3.0, 0.3, 0.5, 0, 0)
        cmds[frame] = core.on_tick(0)
    u = cmds["world"].u
    assert (cmds["world"].linear_x, cmds["world"].linear_y) == (u[0], u[1])
    np.testing.assert_allclose((cmds["body"].linear_x, cmds["body"].linear_y),
                               world_to_body(u[0], u[1], 0.5), atol=1e-15)


@pytest.mark.parametrize("kw, words", [
    ({"cmd_mode": "tank"}, ["cmd_mode", "tank", "holonomic"]),
    ({"cmd_frame": "map"}, ["cmd_frame", "map", "body"]),
    ({"look_ahead": 0.0}, ["look_ahead", "> 0"]),
    ({"max_angular": -1.0}, ["max_angular", "> 0"]),
])
def test_command_settings_are_checked(kw, words):
    with pytest.raises(ConfigError) as info:
        CommandSettings(**kw)
    for w in words:
        assert w in str(info.value)

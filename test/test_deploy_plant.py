"""The plant, and the whole deployment loop without ROS: controllers, plant and monitor cores
driven in lockstep by plain Python, as the nodes drive them with messages.
"""

import math

import numpy as np
import pytest

from stl_pi2_ros.deploy.controller import CommandSettings
from stl_pi2_ros.deploy.barrier import MONITOR, CommandBarrier, StartGate
from stl_pi2_ros.deploy.plant import HeldCommands, PlantCore, latency_steps, lockstep_rollout
from stl_pi2_ros.core.conditions import Conditions
from stl_pi2_ros.deploy.run import load_run
from stl_pi2_ros.errors import ConfigError

#: the unicycle settings of the checks: see unicycle_settings() below
LOOK_AHEAD, MAX_LINEAR, MAX_ANGULAR = 0.1, 1.0, 4.0


def lockstep(run, plant, settings, *, add_drift, look_ahead=0.0):
    """``lockstep_rollout``, and the task points it sampled, (T+1, n)."""
    monitor = lockstep_rollout(run, plant, settings, add_drift=add_drift, look_ahead=look_ahead)
    assert monitor.verdict is not None and monitor.trace.done
    return monitor, monitor.trace.x


def test_holonomic_deployment_through_the_plant_is_the_training_rollout(consensus_run):
    run_dir, result = consensus_run
    run = load_run(run_dir)
    plant = PlantCore(run.scenario, robot_model="holonomic", add_drift=True)
    monitor, x = lockstep(run, plant, CommandSettings(cmd_frame="body"), add_drift=False)
    x_ref, _ = result.trajectory
    np.testing.assert_array_equal(x, x_ref)            # the same kernels in the same order
    assert monitor.verdict["robustness"] == result.final["robustness"]
    assert monitor.verdict["cost"] == pytest.approx(result.final["cost"], rel=1e-9)


def test_controllers_adding_the_drift_to_a_plant_without_it(consensus_run):
    run_dir, result = consensus_run
    run = load_run(run_dir)
    plant = PlantCore(run.scenario, robot_model="holonomic", add_drift=False)
    monitor, x = lockstep(run, plant, CommandSettings(cmd_frame="world"), add_drift=True)
    assert np.abs(x - result.trajectory[0]).max() < 1e-9
    assert monitor.verdict["robustness"] == pytest.approx(result.final["robustness"], abs=1e-9)


def unicycle_settings():
    """l = 0.1 m: with 4 rad/s the point moves sideways at up to l w_max = 0.4 m/s, enough once
    the robot faces its path; a smaller l saturates the turn rate (the point lags, rho drops),
    a larger one moves the axle further from the funnel-following point (it is l away).
    """
    return CommandSettings(cmd_mode="unicycle", look_ahead=LOOK_AHEAD, max_linear=MAX_LINEAR,
                           max_angular=MAX_ANGULAR)


def test_unicycles_meet_rho_min_on_the_navigation_task(nav_run):
    run_dir, result = nav_run
    run = load_run(run_dir)
    x_ref, _ = result.trajectory
    d = x_ref[1] - x_ref[0]
    yaw0 = math.atan2(d[1], d[0])                      # facing the way the policy goes first
    plant = PlantCore(run.scenario, robot_model="unicycle", add_drift=False,
                      initial_yaw=[yaw0], look_ahead=LOOK_AHEAD)
    monitor, p = lockstep(run, plant, unicycle_settings(), add_drift=True,
                          look_ahead=LOOK_AHEAD)
    np.testing.assert_array_equal(p[0], run.scenario.x0)   # the point starts where training did
    rho = monitor.verdict["robustness"]
    assert rho >= run.scenario.rho_min, monitor.verdict
    assert abs(rho - result.final["robustness"]) < 5e-3
    assert np.abs(p - x_ref).max() < 0.05              # the point follows the learned path


def test_noise_is_drawn_from_the_generator(nav_run):
    s = load_run(nav_run[0]).scenario
    a = PlantCore(s, noise_std=0.2, rng=np.random.default_rng(4))
    b = PlantCore(s, noise_std=0.2, rng=np.random.default_rng(4))
    w = np.random.default_rng(4).standard_normal(2) * 0.2
    for p in (a, b):
        p.step([(0.5, 0.0, 0.0)])
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_allclose(a.x, s.x0 + s.dt * (np.array([0.5, 0.0]) + w), atol=1e-15)
    with pytest.raises(ValueError, match="Generator"):
        PlantCore(s, noise_std=0.2)


def test_start_offset_is_evaluates_disc_draw_before_the_noise(consensus):
    s, r0 = consensus, 0.02
    p = PlantCore(s, add_drift=False, noise_std=0.1, rng=np.random.default_rng(7),
                  start_offset=r0)
    rng = np.random.default_rng(7)
    offset = Conditions(start_offset=r0).offsets(rng, 1, s.R)[0]
    np.testing.assert_array_equal(p.x, s.x0 + offset)
    np.testing.assert_array_equal(p.x0, p.x)
    dist = np.hypot(*(p.x - s.x0).reshape(s.R, 2).T)
    assert np.all(dist <= r0) and np.all(dist > 0)
    # the noise comes after the offset from the same generator
    w = rng.standard_normal(2 * s.R) * 0.1
    p.step([(0.0, 0.0, 0.0)] * s.R)
    np.testing.assert_allclose(p.x, s.x0 + offset + s.dt * w, atol=1e-15)
    np.testing.assert_array_equal(PlantCore(s, rng=np.random.default_rng(7)).x, s.x0)
    for bad in (-0.1, float("nan")):
        with pytest.raises(ConfigError, match="start_offset"):
            PlantCore(s, rng=np.random.default_rng(7), start_offset=bad)
    with pytest.raises(ValueError, match="Generator"):
        PlantCore(s, start_offset=r0)


def test_the_rollout_ends_at_T(nav_run):
    s = load_run(nav_run[0]).scenario
    p = PlantCore(s)
    for _ in range(s.T):
        p.step([(0.0, 0.0, 0.0)])
    assert p.done
    with pytest.raises(RuntimeError, match="ended at step 200"):
        p.step([(0.0, 0.0, 0.0)])


def test_plant_settings_are_checked(consensus, navigation):
    with pytest.raises(ConfigError, match="a unicycle cannot be pushed sideways"):
        PlantCore(consensus, robot_model="unicycle", add_drift=True)
    PlantCore(navigation, robot_model="unicycle", add_drift=True)   # no coupling: nothing to add
    with pytest.raises(ConfigError, match="robot_model = 'boat'"):
        PlantCore(navigation, robot_model="boat")
    with pytest.raises(ConfigError, match="initial_yaw .* expected 3 finite headings"):
        PlantCore(consensus, initial_yaw=[0.0, 1.0])
    with pytest.raises(ConfigError, match="noise_std"):
        PlantCore(navigation, noise_std=-1.0)


def test_command_barrier_verdicts():
    b = CommandBarrier(["a", "b"])
    assert b.offer("a", 0, (1, 0, 0)) == "stale"           # nothing expected yet
    b.expect(10)
    assert b.offer("a", 5, (1, 0, 0)) == "stale"
    assert b.offer("a", 20, (1, 0, 0)) == "early"
    assert b.offer("c", 10, (1, 0, 0)) == "unknown"
    assert b.offer("b", 10, (2, 0, 0)) == "accepted" and b.missing == ["a"]
    assert b.offer("b", 10, (9, 0, 0)) == "duplicate"
    assert b.offer("a", 10, (1, 0, 0)) == "complete"
    assert b.ordered() == [(1, 0, 0), (2, 0, 0)]
    assert b.counts == {"stale": 2, "early": 1, "duplicate": 1, "unknown": 1}


def test_held_commands_time_out_to_zero():
    h = HeldCommands(["a", "b"], 0.1)
    h.update("a", 0, (1.0, 2.0, 0.5))
    assert h.current(100_000_000) == [(1.0, 2.0, 0.5), (0.0, 0.0, 0.0)]
    assert h.current(100_000_001) == [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]


# ----- the waits: the start gate and the monitor's acknowledgement ---------------------------
def test_start_gate_opens_once_everyone_is_ready():
    g = StartGate(["robot1", "robot2", MONITOR])
    assert not g.open and g.missing == ["robot1", "robot2", MONITOR]
    assert g.ready("robot2") and not g.ready("robot2")            # a repeat: nothing new
    assert not g.ready("robot9") and g.unknown == 1
    assert g.ready(MONITOR) and g.missing == ["robot1"] and not g.open
    assert g.ready("robot1") and g.open
    with pytest.raises(ValueError, match="repeat"):
        StartGate(["a", "a"])


def test_the_barrier_waits_for_the_monitors_acknowledgement():
    b = CommandBarrier(["a"], acks=(MONITOR,))
    b.expect(10)
    assert b.offer("a", 10, (1, 0, 0)) == "accepted" and b.missing == [MONITOR]
    assert b.offer(MONITOR, 5) == "stale" and b.offer(MONITOR, 20) == "early"
    assert b.offer(MONITOR, 10) == "complete"
    assert b.offer(MONITOR, 10) == "duplicate"
    b.expect(20)                                                  # a new step: both again
    assert b.missing == ["a", MONITOR]
    assert b.offer(MONITOR, 20) == "accepted" and b.offer("a", 20, (0, 0, 0)) == "complete"


def test_lockstep_verdict_is_exact_and_its_cost_is_the_commands(consensus_run):
    run_dir, result = consensus_run
    run = load_run(run_dir)
    plant = PlantCore(run.scenario, robot_model="holonomic", add_drift=True)
    monitor, x = lockstep(run, plant, CommandSettings(cmd_frame="body"), add_drift=False)
    v = monitor.verdict
    assert v["exact"] is True and v["held_samples"] == 0 and v["held_inputs"] == 0
    assert v["cost_from"] == "commands"
    np.testing.assert_array_equal(monitor.inputs.u, result.trajectory[1])   # the bits sent


# ----- latency -------------------------------------------------------------------------------
def reference_latency_rollout(run, d):
    """``stl-pi2 evaluate --latency``'s definition as a plain loop of ``Model.commands`` and
    ``Model.integrate``: ``u_k = sat(u_hat(x_{max(k-d, 0)}, t_k) + k_k)``.
    """
    s, law = run.scenario, run.law
    x = np.empty((s.T + 1, s.n))
    u = np.empty((s.T, s.m))
    x[0] = s.x0
    for k in range(s.T):
        seen = x[max(k - d, 0)]
        u[k] = s.model.commands(seen[None], k, run.kff[k][None], law.code, law.gain)[0]
        x[k + 1] = s.model.integrate(x[k][None], u[k][None], None)[0]
    return x, u


@pytest.mark.parametrize("d", [1, 2, 5])
def test_plant_latency_is_evaluates_definition(consensus_run, d):
    run = load_run(consensus_run[0])
    s = run.scenario
    plant = PlantCore(s, robot_model="holonomic", add_drift=True, latency_steps=d)
    monitor, x = lockstep(run, plant, CommandSettings(cmd_frame="world"), add_drift=False)
    x_ref, u_ref = reference_latency_rollout(run, d)
    np.testing.assert_array_equal(x, x_ref)
    np.testing.assert_array_equal(monitor.inputs.u, u_ref)
    v = monitor.verdict
    assert v["robustness"] == float(s.task.robustness(x_ref))
    assert v["cost"] == pytest.approx(float(s.cost(x_ref, u_ref)), rel=1e-12)
    assert v["exact"] is True
    # latency changes the rollout (a test that cannot fail would not)
    assert np.abs(x_ref - reference_latency_rollout(run, 0)[0]).max() > 1e-6
    # and it is the fused rollout's latency (what stl-pi2 evaluate --latency runs)
    law = run.law
    x_fused, u_fused = s.model.rollout(run.kff[None], None, law.code, law.gain, latency=d)
    np.testing.assert_allclose(x, x_fused[0], rtol=0, atol=1e-12)
    assert v["cost"] == pytest.approx(float(s.cost(x_fused[0], u_fused[0])), rel=1e-9)


def test_latency_zero_is_the_training_rollout_and_seen_poses_lag(consensus_run):
    run_dir, result = consensus_run
    run = load_run(run_dir)
    np.testing.assert_array_equal(reference_latency_rollout(run, 0)[0], result.trajectory[0])
    p = PlantCore(run.scenario, latency_steps=2)
    poses = []
    for _ in range(4):
        poses.append(p.pose(0))
        assert p.seen_pose(0) == poses[max(len(poses) - 3, 0)]
        p.step([(0.5, 0.0, 0.0)] * 3)
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="latency"):
            PlantCore(run.scenario, latency_steps=bad)


def test_latency_in_seconds_is_a_whole_number_of_steps():
    assert latency_steps(0.0, 0.01) == 0 and latency_steps(0.05, 0.01) == 5
    assert latency_steps(0.15, 0.05) == 3                       # 2.9999999999999996 steps
    with pytest.raises(ConfigError, match="latency = 0.015 s: expected a whole number of steps"):
        latency_steps(0.015, 0.01)
    for bad in (-0.01, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="latency = .* finite number >= 0"):
            latency_steps(bad, 0.01)

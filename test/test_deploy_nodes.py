"""The deployment nodes under ROS 2: plant, deploy-mode controllers and monitor in one process
(their own Context, one SingleThreadedExecutor spun until a deadline, no sleeps).

Checks: deploying through a noise-free lockstep plant reproduces the learned trajectory and
the monitor's verdict is exact (nothing held, the cost of the commands sent); unicycles meet
rho_min on the navigation task; a pose topic that stops stops the robot within the timeout;
the verdict is the one ``stl-pi2 evaluate`` gives; the plant waits for a monitor that comes
late; the plant's latency is evaluate's definition; bad poses from a second publisher move
nothing; the deploy controller's lifecycle transitions. Every node in its own process, with
the CPU loaded: ``test_deploy_processes.py`` (slow).
"""

import json
import math
import time

import pytest

rclpy = pytest.importorskip("rclpy")

import numpy as np  # noqa: E402
from geometry_msgs.msg import PoseStamped, TwistStamped  # noqa: E402
from rclpy.exceptions import InvalidParameterValueException  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Float64MultiArray, Header, String  # noqa: E402

from stl_pi2_ros import cli  # noqa: E402
from stl_pi2_ros.nodes.common import stamp  # noqa: E402
from stl_pi2_ros.nodes.deploy_common import (CMD_QOS, START_QOS, TOPIC_ROBUSTNESS,  # noqa: E402
                                             TOPIC_START, TOPIC_VERDICT, controller_remaps,
                                             time_ns)
from stl_pi2_ros.nodes.deploy_controller import DeployControllerNode  # noqa: E402
from stl_pi2_ros.nodes.monitor import MonitorNode  # noqa: E402
from stl_pi2_ros.nodes.plant import PlantNode  # noqa: E402

#: the unicycle settings, as in test_deploy_plant.unicycle_settings (why: see there)
LOOK_AHEAD, MAX_ANGULAR = 0.1, 4.0


def P(name, value):
    return Parameter(name, value=value)


def remaps(robot):
    """The controller's remaps of deploy.launch.py, as command-line arguments."""
    out = ["--ros-args"]
    for src, dst in controller_remaps(robot):
        out += ["-r", f"{src}:={dst}"]
    return out


def controller(context, robot, overrides, *, autostart=True, extra_args=()):
    """A deploy controller of ``robot`` as deploy.launch.py starts it (remaps, autostart)."""
    return DeployControllerNode(context=context, namespace=robot,
                                cli_args=remaps(robot) + list(extra_args),
                                parameter_overrides=[*overrides, P("autostart", autostart)])


class Graph:
    def __init__(self, context):
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        assert self.executor.add_node(node)
        return node

    def spin_until(self, condition, timeout, what=""):
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"not reached within {timeout} s: {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()


@pytest.fixture
def graph(context):
    g = Graph(context)
    yield g
    g.close()


class Ears:
    """Records /monitor/robustness, the latched /monitor/verdict and some cmd_vel."""

    def __init__(self, graph, cmd_robot=None):
        self.node = graph.add(rclpy.create_node("ears", context=graph.context))
        self.robustness, self.verdicts, self.cmd = [], [], []
        self.node.create_subscription(Float64MultiArray, TOPIC_ROBUSTNESS,
                                      lambda m: self.robustness.append(np.array(m.data)),
                                      CMD_QOS)
        self.node.create_subscription(String, TOPIC_VERDICT,
                                      lambda m: self.verdicts.append(json.loads(m.data)),
                                      START_QOS)
        if cmd_robot:
            self.node.create_subscription(TwistStamped, f"/{cmd_robot}/cmd_vel",
                                          self.cmd.append, CMD_QOS)


def lockstep_deploy(graph, run_dir, robots, *, mode="holonomic", yaw=None, latency=0.0,
                    monitor=True):
    """Plant (lockstep, noise-free), one controller per robot and the monitor."""
    unicycle = mode == "unicycle"
    offset = LOOK_AHEAD if unicycle else 0.0
    plant = [P("run_dir", str(run_dir)), P("lockstep", True), P("noise", False),
             P("robot_model", mode), P("add_drift", not unicycle), P("look_ahead", offset),
             P("latency", latency)]
    if yaw is not None:
        plant.append(P("initial_yaw", yaw))
    graph.add(PlantNode(context=graph.context, parameter_overrides=plant))
    sim = [P("run_dir", str(run_dir)), P("use_sim_time", True), P("sync", True)]
    late = [f"/{r}/pose:=/{r}/pose_delayed" for r in robots] if latency else []
    controllers = [graph.add(controller(
        graph.context, r, [*sim, P("cmd_mode", mode), P("add_drift", unicycle),
                           P("look_ahead", LOOK_AHEAD), P("max_linear", 1.0),
                           P("max_angular", MAX_ANGULAR)],
        extra_args=[a for m in late for a in ("-r", m)])) for r in robots]
    mon = add_monitor(graph, sim + [P("look_ahead", offset)]) if monitor else None
    return controllers, mon


def add_monitor(graph, overrides):
    return graph.add(MonitorNode(context=graph.context, parameter_overrides=overrides))


# ----- (1) holonomic, lockstep, noise-free: the learned trajectory ---------------------------
def test_holonomic_deploy_through_the_lockstep_plant_reproduces_the_learned_policy(
        graph, consensus_run):
    run_dir, result = consensus_run
    s = result.scenario
    ears = Ears(graph)
    controllers, monitor = lockstep_deploy(graph, run_dir, s.robots)
    graph.spin_until(lambda: ears.verdicts, 240, "the verdict")
    v = ears.verdicts[-1]
    assert set(v) >= {"cost", "robustness", "subtask_robustness", "satisfied", "run_dir"}
    assert abs(v["robustness"] - result.final["robustness"]) <= 1e-6
    assert v["robustness"] == result.final["robustness"]          # in fact to the bit
    np.testing.assert_array_equal(monitor.core.trace.x, result.trajectory[0])
    assert v["cost"] == pytest.approx(result.final["cost"], rel=1e-9)
    assert v["satisfied"] == (result.final["robustness"] >= s.rho_min)
    assert v["run_dir"] == str(run_dir)
    assert all(c.core.counts["stale"] == 0 for c in controllers)
    # exact: no sample held (the plant waited for the monitor), the cost of the commands sent
    assert v["exact"] is True and v["held_samples"] == 0 and v["held_inputs"] == 0
    assert v["cost_from"] == "commands" and sum(v["rejected_poses"].values()) == 0
    np.testing.assert_array_equal(monitor.core.inputs.u, result.trajectory[1])
    # /monitor/robustness: one 4 x M message per step; its last rows are the final values
    graph.spin_until(lambda: len(ears.robustness) == s.T + 1, 10, "every status")
    M = len(s.subtasks)
    last = ears.robustness[-1].reshape(4, M)
    np.testing.assert_array_equal(last[3], v["subtask_robustness"])
    np.testing.assert_array_equal(last[2], [st.funnel.rho_max for st in s.subtasks])


# ----- (2) unicycles meet rho_min on the simple navigation task ------------------------------
def test_unicycle_deploy_meets_rho_min_on_navigation(graph, nav_run):
    run_dir, result = nav_run
    s = result.scenario
    x = result.trajectory[0]
    yaw0 = math.atan2(x[1, 1] - x[0, 1], x[1, 0] - x[0, 0])     # facing its first step
    ears = Ears(graph, cmd_robot="robot1")
    lockstep_deploy(graph, run_dir, s.robots, mode="unicycle", yaw=[yaw0])
    graph.spin_until(lambda: ears.verdicts, 120, "the verdict")
    v = ears.verdicts[-1]
    assert v["robustness"] >= s.rho_min and v["satisfied"], v
    assert any(c.twist.angular.z != 0.0 for c in ears.cmd)        # it turned
    assert all(c.twist.linear.y == 0.0 for c in ears.cmd)         # never sideways


# ----- (3) a pose topic that stops stops the robot -------------------------------------------
def test_a_pose_topic_that_stops_stops_the_robot_within_the_timeout(graph, nav_run):
    run_dir, _ = nav_run
    timeout, dt = 0.3, 0.05
    ctrl = graph.add(controller(graph.context, "robot1", [P("run_dir", str(run_dir)),
                                                          P("pose_timeout", timeout)]))
    ears = Ears(graph, cmd_robot="robot1")
    robot = graph.add(rclpy.create_node("robot", context=graph.context))
    pose_pub = robot.create_publisher(PoseStamped, "/robot1/pose", CMD_QOS)
    start_pub = robot.create_publisher(Header, TOPIC_START, START_QOS)
    sent = []

    def publish_pose():
        msg = PoseStamped()
        msg.header.stamp = robot.get_clock().now().to_msg()
        msg.header.frame_id = "world"
        msg.pose.position.x, msg.pose.position.y = 3.0, 0.3
        msg.pose.orientation.w = 1.0
        pose_pub.publish(msg)
        sent.append(time_ns(msg.header.stamp))

    timer = robot.create_timer(0.02, publish_pose)
    graph.spin_until(lambda: len(sent) >= 3 and pose_pub.get_subscription_count() > 0, 10,
                     "poses flowing")
    start_pub.publish(Header(stamp=stamp(robot.get_clock().now().nanoseconds)))

    def moving():
        return [c for c in ears.cmd if c.twist.linear.x or c.twist.linear.y]

    graph.spin_until(lambda: len(moving()) >= 10, 10, "the robot driving")
    robot.destroy_timer(timer)                       # the pose topic stops
    t_last = sent[-1]
    graph.spin_until(lambda: any(time_ns(c.header.stamp) > t_last and not c.twist.linear.x
                                 and not c.twist.linear.y for c in ears.cmd), 5, "a stop")
    stopped = min(time_ns(c.header.stamp) for c in ears.cmd
                  if time_ns(c.header.stamp) > t_last and not c.twist.linear.x)
    # the first tick that finds the pose older than the timeout sends zero: one step for the
    # phase of the ticks, one for the executor's lateness
    assert (stopped - t_last) / 1e9 <= timeout + 2 * dt
    assert ctrl.core.counts["stale"] >= 1 and ctrl.core.watch.stale == ("robot1",)
    late = [c for c in moving() if time_ns(c.header.stamp) > t_last + (timeout + dt) * 1e9]
    assert not late                                  # never drives on stale information
    n = len(moving())
    robot.create_timer(0.02, publish_pose)          # poses again: it resumes
    graph.spin_until(lambda: len(moving()) > n, 5, "the robot resuming")
    assert ctrl.core.watch.stale == ()


# ----- (4) the monitor's verdict is stl-pi2 evaluate's ---------------------------------------
def test_the_monitors_final_robustness_is_stl_pi2_evaluates(graph, nav_run, capsys):
    run_dir, result = nav_run
    ears = Ears(graph)
    lockstep_deploy(graph, run_dir, result.scenario.robots)
    graph.spin_until(lambda: ears.verdicts, 120, "the verdict")
    assert cli.main(["evaluate", str(run_dir), "--runs", "3"]) == 0     # no noise: 3 alike
    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    assert evaluation["noise"] is False
    v = ears.verdicts[-1]
    assert v["robustness"] == evaluation["robustness_mean"]
    assert v["cost"] == pytest.approx(evaluation["cost_mean"], abs=1e-9)
    assert v["exact"] is True and v["held_samples"] == 0


# ----- parameters ----------------------------------------------------------------------------
@pytest.mark.parametrize("cls", [DeployControllerNode, MonitorNode, PlantNode])
def test_a_missing_run_directory_is_refused(context, tmp_path, cls):
    # the managed controller refuses at configure: with autostart, at startup
    with pytest.raises(InvalidParameterValueException) as info:
        cls(context=context, namespace="robot1",
            parameter_overrides=[P("run_dir", str(tmp_path / "nope")), P("autostart", True)])
    assert "run_dir" in str(info.value) and "no such directory" in str(info.value)


def test_bad_deploy_parameters_are_refused(context, nav_run):
    run_dir = str(nav_run[0])
    for overrides, words in (
            ([P("cmd_mode", "tank")], ["cmd_mode", "holonomic"]),
            ([P("robot", "robot7")], ["robot7", "robot1"]),
            ([P("robot1.pose_type", "gps")], ["pose_type", "odom"]),
            ([P("pose_timeout", 0.0)], ["pose_timeout", "out of range", "Min: 1e-09"])):
        with pytest.raises(InvalidParameterValueException) as info:
            DeployControllerNode(context=context, namespace="robot1",
                                 parameter_overrides=[P("run_dir", run_dir), *overrides,
                                                      P("autostart", True)])
        for w in words:
            assert w in str(info.value)


@pytest.mark.parametrize("cls", [DeployControllerNode, MonitorNode, PlantNode])
def test_every_deploy_node_has_the_executor_parameter_spin_node_reads(context, nav_run, cls):
    # spin_node() (every node's main) reads `executor`: a node without it dies at startup
    node = cls(context=context, namespace="robot1",
               parameter_overrides=[P("run_dir", str(nav_run[0])), P("executor", "single")])
    try:
        assert node.get_parameter("executor").value == "single"
    finally:
        node.destroy_node()
    with pytest.raises(InvalidParameterValueException) as info:
        cls(context=context, namespace="robot1",
            parameter_overrides=[P("run_dir", str(nav_run[0])), P("executor", "threads")])
    assert "executor" in str(info.value) and "events" in str(info.value)


# ----- the plant waits for everyone, the monitor included ------------------------------------
def test_the_plant_waits_for_a_monitor_that_comes_late(graph, nav_run):
    run_dir, result = nav_run
    ears = Ears(graph)
    lockstep_deploy(graph, run_dir, result.scenario.robots, monitor=False)
    plant = graph.nodes[1]
    assert isinstance(plant, PlantNode)
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        graph.executor.spin_once(timeout_sec=0.05)
    # the controller, too, is ready only once the monitor hears its inputs (ReadyAnnouncer)
    assert not plant.started and plant.core.t == 0
    assert sorted(plant.gate.missing) == ["monitor", "robot1"]
    add_monitor(graph, [P("run_dir", str(run_dir)), P("use_sim_time", True), P("sync", True)])
    graph.spin_until(lambda: ears.verdicts, 120, "the verdict")
    v = ears.verdicts[-1]
    assert v["exact"] is True and v["held_samples"] == 0
    assert v["robustness"] == result.final["robustness"]


# ----- latency -------------------------------------------------------------------------------
def test_the_plants_latency_in_lockstep_is_evaluates_definition(graph, consensus_run):
    from test_deploy_plant import reference_latency_rollout
    from stl_pi2_ros.deploy.run import load_run

    run_dir, result = consensus_run
    run = load_run(run_dir)
    s = run.scenario
    ears = Ears(graph)
    _, monitor = lockstep_deploy(graph, run_dir, s.robots, latency=2 * s.dt)
    graph.spin_until(lambda: ears.verdicts, 240, "the verdict")
    x_ref, u_ref = reference_latency_rollout(run, 2)
    np.testing.assert_array_equal(monitor.core.trace.x, x_ref)
    v = ears.verdicts[-1]
    assert v["robustness"] == float(s.task.robustness(x_ref)) != result.final["robustness"]
    assert v["cost"] == pytest.approx(float(s.cost(x_ref, u_ref)), rel=1e-9)
    assert v["exact"] is True


# ----- bad poses must not move a robot -------------------------------------------------------
def real_time_run(graph, run_dir, *, attack=None, timeout=60):
    """Plant (real time, noise-free), the controller(s) and the monitor; ``attack(node)``
    starts a second publisher. Returns (plant, controllers, monitor, verdict).
    """
    from stl_pi2_ros.deploy.run import load_run
    robots = load_run(run_dir).scenario.robots
    ears = Ears(graph)
    plant = graph.add(PlantNode(context=graph.context, parameter_overrides=[
        P("run_dir", str(run_dir)), P("noise", False), P("start_delay", 0.5)]))
    ctrls = [graph.add(controller(graph.context, r, [P("run_dir", str(run_dir)),
                                                     P("add_drift", False)]))
             for r in robots]
    mon = add_monitor(graph, [P("run_dir", str(run_dir))])
    if attack is not None:
        attack(graph.add(rclpy.create_node("intruder", context=graph.context)))
    graph.spin_until(lambda: ears.verdicts, timeout, "the verdict")
    return plant, ctrls, mon, ears.verdicts[-1]


def bad_pose_publisher(robot, sent):
    """At 20 Hz on /<robot>/pose, in turn: NaN, inf, frame_id map, a stamp 10 s ahead, a jump
    to x = 99 m (each otherwise a plausible pose).
    """
    def start(node):
        pub = node.create_publisher(PoseStamped, f"/{robot}/pose", CMD_QOS)

        def send():
            kind = len(sent) % 5
            msg = PoseStamped()
            now = node.get_clock().now().nanoseconds
            msg.header.stamp = stamp(now + (10_000_000_000 if kind == 3 else 0))
            msg.header.frame_id = "map" if kind == 2 else "world"
            msg.pose.position.x = [math.nan, math.inf, 3.0, 3.0, 99.0][kind]
            msg.pose.position.y = 0.3
            msg.pose.orientation.w = 1.0
            pub.publish(msg)
            sent.append(kind)
        node.create_timer(0.05, send)
    return start


def test_bad_poses_from_a_second_publisher_move_nothing(context, nav_run):
    """The navigation robot in real time, clean and with an intruder on its pose topic: it
    ends where the clean run ends and the verdict stays satisfied; both the controller and
    the monitor count every kind of bad pose.
    """
    run_dir, result = nav_run
    robot = result.scenario.robots[0]
    ends, verdicts = [], []
    for attack in (None, bad_pose_publisher(robot, sent := [])):
        g = Graph(context)
        try:
            plant, ctrls, mon, v = real_time_run(g, run_dir, attack=attack)
            ends.append(plant.core.x.copy())
            verdicts.append(v)
            if attack is not None:
                counts = ctrls[0].core.filter.counts[robot]
        finally:
            g.close()
    clean, attacked = verdicts
    # the verdict of the attacked run is the clean run's (real time: within the jitter). The
    # clean real-time run itself is not always satisfied on a loaded 2-core machine (seen:
    # rho = 0.0392 against rho_min 0.05; issue #17), so the check is "as clean", not "satisfied"
    # In one process the real-time runs jitter: the attacked rho was the clean one to the bit
    # in two runs and 0.015 below it in a third; unfiltered, the attack gave rho = -56
    assert abs(attacked["robustness"] - clean["robustness"]) < 0.05, verdicts
    assert np.abs(ends[1] - ends[0]).max() < 0.05, ends
    assert len(sent) >= 100                                         # 5 s or more of it
    assert all(counts[k] > 0 for k in ("non_finite", "frame", "future", "jump")), counts
    assert all(attacked["rejected_poses"][k] > 0 for k in counts), attacked
    assert sum(clean["rejected_poses"].values()) == 0
    assert attacked["exact"] is False                               # real time says so


# ----- the managed deploy controller ---------------------------------------------------------
def test_the_deploy_controllers_lifecycle(graph, nav_run, run_copy):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.lifecycle import TransitionCallbackReturn as R

    run_dir = run_copy(nav_run[0])
    ears = Ears(graph, cmd_robot="robot1")
    ctrl = graph.add(controller(graph.context, "robot1", [P("run_dir", str(run_dir))],
                                autostart=False))
    robot = graph.add(rclpy.create_node("robot", context=graph.context))
    assert ctrl.core is None                                        # unconfigured
    assert robot.count_publishers("/robot1/cmd_vel") == 0
    # `ros2 lifecycle set /robot1/deploy_controller configure` is this service call
    change = robot.create_client(ChangeState, "/robot1/deploy_controller/change_state")
    get = robot.create_client(GetState, "/robot1/deploy_controller/get_state")
    graph.spin_until(lambda: change.service_is_ready() and get.service_is_ready(), 10,
                     "the lifecycle services")
    done = change.call_async(ChangeState.Request(
        transition=Transition(id=Transition.TRANSITION_CONFIGURE)))
    graph.spin_until(done.done, 10, "configure")
    assert done.result().success and ctrl.core is not None
    state = get.call_async(GetState.Request())
    graph.spin_until(state.done, 10, "get_state")
    assert state.result().current_state.label == "inactive"
    # inactive: poses and the start are read, no command goes out
    pose_pub = robot.create_publisher(PoseStamped, "/robot1/pose", CMD_QOS)
    start_pub = robot.create_publisher(Header, TOPIC_START, START_QOS)

    def publish_pose():
        msg = PoseStamped()
        msg.header.stamp = robot.get_clock().now().to_msg()
        msg.header.frame_id = "world"
        msg.pose.position.x, msg.pose.position.y = 3.0, 0.3
        msg.pose.orientation.w = 1.0
        pose_pub.publish(msg)

    robot.create_timer(0.02, publish_pose)
    start_pub.publish(Header(stamp=stamp(robot.get_clock().now().nanoseconds)))
    graph.spin_until(lambda: ctrl.core.clock.started, 10, "the start")
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        graph.executor.spin_once(timeout_sec=0.02)
    assert ears.cmd == [] and ctrl.published == 0
    # activate: commands flow
    assert ctrl.trigger_activate() == R.SUCCESS
    graph.spin_until(lambda: len(ears.cmd) >= 5, 10, "commands")
    assert any(c.twist.linear.x or c.twist.linear.y for c in ears.cmd)
    # deactivate: one zero command, then silence
    graph.spin_until(lambda: ears.cmd[-1].twist.linear.x or ears.cmd[-1].twist.linear.y, 5,
                     "driving")
    before = ctrl.published
    assert ctrl.trigger_deactivate() == R.SUCCESS
    assert ctrl.published == before + 1                             # the one zero command
    graph.spin_until(lambda: not (ears.cmd[-1].twist.linear.x or ears.cmd[-1].twist.linear.y),
                     5, "the zero command")
    n = len(ears.cmd)
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        graph.executor.spin_once(timeout_sec=0.02)
    assert ctrl.published == before + 1 and len(ears.cmd) == n      # then silence
    last = ears.cmd[-1].twist
    assert (last.linear.x, last.linear.y, last.angular.z) == (0.0, 0.0, 0.0)
    # cleanup releases everything; configure again reloads and checks the run directory
    assert ctrl.trigger_cleanup() == R.SUCCESS
    assert ctrl.core is None
    graph.spin_until(lambda: robot.count_publishers("/robot1/cmd_vel") == 0, 5,
                     "the publisher gone")
    (run_dir / "theta.npz").unlink()
    assert ctrl.trigger_configure() == R.FAILURE
    assert "theta.npz" in ctrl.failure and ctrl.core is None
    import shutil
    shutil.copy(nav_run[0] / "theta.npz", run_dir / "theta.npz")
    assert ctrl.trigger_configure() == R.SUCCESS and ctrl.core is not None

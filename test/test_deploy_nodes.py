"""The deployment nodes under ROS 2: plant, deploy-mode controllers and monitor in one process
(their own Context, one SingleThreadedExecutor spun until a deadline, no sleeps).

The four checks of the issue: deploying through a noise-free lockstep plant reproduces the
learned trajectory's robustness; unicycles meet rho_min on the navigation task; a pose topic
that stops stops the robot within the timeout; the monitor's final robustness is the one
``stl-pi2 evaluate`` gives for the same trajectory.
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
                                             TOPIC_START, TOPIC_VERDICT, time_ns)
from stl_pi2_ros.nodes.deploy_controller import DeployControllerNode  # noqa: E402
from stl_pi2_ros.nodes.monitor import MonitorNode  # noqa: E402
from stl_pi2_ros.nodes.plant import PlantNode  # noqa: E402

#: the unicycle settings, as in test_deploy_plant.unicycle_settings (why: see there)
LOOK_AHEAD, MAX_ANGULAR = 0.1, 4.0


def P(name, value):
    return Parameter(name, value=value)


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


def lockstep_deploy(graph, run_dir, robots, *, mode="holonomic", yaw=None):
    """Plant (lockstep, noise-free), one controller per robot and the monitor."""
    unicycle = mode == "unicycle"
    offset = LOOK_AHEAD if unicycle else 0.0
    plant = [P("run_dir", str(run_dir)), P("lockstep", True), P("noise", False),
             P("robot_model", mode), P("add_drift", not unicycle), P("look_ahead", offset)]
    if yaw is not None:
        plant.append(P("initial_yaw", yaw))
    graph.add(PlantNode(context=graph.context, parameter_overrides=plant))
    sim = [P("run_dir", str(run_dir)), P("use_sim_time", True), P("sync", True)]
    controllers = [graph.add(DeployControllerNode(
        context=graph.context, namespace=r, parameter_overrides=[
            *sim, P("cmd_mode", mode), P("add_drift", unicycle), P("look_ahead", LOOK_AHEAD),
            P("max_linear", 1.0), P("max_angular", MAX_ANGULAR)])) for r in robots]
    monitor = graph.add(MonitorNode(context=graph.context, parameter_overrides=[
        *sim, P("look_ahead", offset)]))
    return controllers, monitor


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
    ctrl = graph.add(DeployControllerNode(context=graph.context, namespace="robot1",
                                          parameter_overrides=[
                                              P("run_dir", str(run_dir)),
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


# ----- parameters ----------------------------------------------------------------------------
@pytest.mark.parametrize("cls", [DeployControllerNode, MonitorNode, PlantNode])
def test_a_missing_run_directory_is_refused(context, tmp_path, cls):
    with pytest.raises(InvalidParameterValueException) as info:
        cls(context=context, namespace="robot1",
            parameter_overrides=[P("run_dir", str(tmp_path / "nope"))])
    assert "run_dir" in str(info.value) and "no such directory" in str(info.value)


def test_bad_deploy_parameters_are_refused(context, nav_run):
    run_dir = str(nav_run[0])
    for overrides, words in (
            ([P("cmd_mode", "tank")], ["cmd_mode", "holonomic"]),
            ([P("robot", "robot7")], ["robot7", "robot1"]),
            ([P("robot1.pose_type", "gps")], ["pose_type", "odom"]),
            ([P("pose_timeout", 0.0)], ["pose_timeout", "> 0"])):
        with pytest.raises(InvalidParameterValueException) as info:
            DeployControllerNode(context=context, namespace="robot1",
                                 parameter_overrides=[P("run_dir", run_dir), *overrides])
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

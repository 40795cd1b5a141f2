"""The ROS 2 node graph, all nodes in one process: one private Context, one executor.

A training through the graph must give the bits of ``stl_pi2_ros.train``; stray commands and
states must be dropped; a missing controller must stop the run cleanly with an error that
names it; bad parameters must be refused with a reason.
"""

import json
import math
import re
import time
from dataclasses import replace

import pytest

rclpy = pytest.importorskip("rclpy")

import numpy as np  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

nodes_common = pytest.importorskip("stl_pi2_ros.nodes.common")

from geometry_msgs.msg import PoseStamped, TwistStamped  # noqa: E402
from rclpy.exceptions import (InvalidParameterTypeException,  # noqa: E402
                              InvalidParameterValueException, ParameterException)
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402

import stl_pi2_ros  # noqa: E402
from stl_pi2_ros.nodes.common import LOCKSTEP_QOS, decode, to_msg  # noqa: E402
from stl_pi2_ros.nodes.controller import ControllerNode  # noqa: E402
from stl_pi2_ros.nodes.learner import LearnerNode  # noqa: E402
from stl_pi2_ros.nodes.simulator import SimulatorNode  # noqa: E402
from stl_pi2_ros.graph.protocol import (TOPIC_STATE, TOPIC_STATUS, Command, State,  # noqa: E402
                                        encode)
from stl_pi2_ros.recording import read_episode  # noqa: E402

SEED = 3


def P(name, value):
    return Parameter(name, value=value)


P_ = P          # where P is a shard prefix


class Graph:
    """Simulator, one controller per robot and the learner in one executor."""

    def __init__(self, context, config_dir, out_dir, *, scenario="consensus.yaml",
                 robots=None, learner=(), simulator=(), shards=1, learning="central"):
        path = str(config_dir / scenario)
        self.context = context
        self.scenario = stl_pi2_ros.load_scenario(path)
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes = []
        self.sims, self.shard_controllers = [], []
        for k in range(shards):
            ns = f"/shard_{k}" if shards > 1 else ""
            self.sims.append(self.add(SimulatorNode(
                context=context, namespace=ns or "/",
                parameter_overrides=[P("scenario", path), P("publish_clock", k == 0),
                                     *simulator])))
            ctrls = {}
            for robot in self.scenario.robots if robots is None else robots:
                ctrls[robot] = self.add(ControllerNode(
                    context=context, namespace=f"{ns}/{robot}",
                    parameter_overrides=[P("scenario", path), P("use_sim_time", True)]))
            self.shard_controllers.append(ctrls)
        self.sim, self.controllers = self.sims[0], self.shard_controllers[0]
        self.learner = self.add(LearnerNode(context=context, parameter_overrides=[
            P("scenario", path), P("seed", SEED), P("out_dir", str(out_dir)),
            P("use_sim_time", True), P("batch_timeout", 60.0), P("startup_timeout", 10.0),
            P("learning", learning), P("shards", shards), *learner]))

    def add(self, node):
        self.nodes.append(node)
        assert self.executor.add_node(node)
        return node

    def remove(self, node):
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def spin_until(self, condition, timeout):
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"not reached within {timeout} s; learner status "
                                     f"{self.learner.status}, error {self.learner.error}")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        for node in list(self.nodes):
            self.remove(node)
        self.executor.shutdown()


@pytest.fixture
def make_graph(context, config_dir, tmp_path):
    graphs = []

    def make(**kwargs):
        g = Graph(context, config_dir, tmp_path / "run", **kwargs)
        graphs.append(g)
        return g

    yield make
    for g in graphs:
        g.close()


def assert_same_training(result, reference):
    """The graph applies the runner's kernels in the same order: equal to the last bit."""
    np.testing.assert_array_equal(result.theta, reference.theta)
    assert len(result.history) == len(reference.history)
    for got, want in zip(result.history, reference.history):
        assert set(got) == set(want)
        for key in want:
            if key != "wall_s":
                np.testing.assert_array_equal(got[key], want[key], err_msg=key)


class Listener:
    """A test node that records what it hears."""

    def __init__(self, graph):
        self.node = graph.add(rclpy.create_node("listener", context=graph.context))
        self.clock, self.cmd_vel, self.pose, self.status = [], [], [], []
        self.node.create_subscription(Clock, "/clock", self.clock.append, 10)
        self.node.create_subscription(TwistStamped, "/robot1/cmd_vel", self.cmd_vel.append,
                                      LOCKSTEP_QOS)
        self.node.create_subscription(PoseStamped, "/robot1/pose", self.pose.append,
                                      LOCKSTEP_QOS)
        self.node.create_subscription(String, TOPIC_STATUS,
                                      lambda m: self.status.append(json.loads(m.data)),
                                      LOCKSTEP_QOS)


# ----- (0) names --------------------------------------------------------------------------------
#: rclpy's own: every node's parameter services, /rosout, /parameter_events, and /clock
#: (subscribed with use_sim_time)
ROS_OWN = ("describe_parameters", "get_parameter_types", "get_parameters", "list_parameters",
           "set_parameters", "set_parameters_atomically", "get_type_description")


def names_of(node):
    """``{(kind, name)}`` of one node's publishers, subscriptions, services and clients,
    without rclpy's own.
    """
    n, ns = node.get_name(), node.get_namespace()
    out = set()
    for kind, get in (("pub", node.get_publisher_names_and_types_by_node),
                      ("sub", node.get_subscriber_names_and_types_by_node),
                      ("srv", node.get_service_names_and_types_by_node),
                      ("cli", node.get_client_names_and_types_by_node)):
        out |= {(kind, name) for name, _ in get(n, ns)
                if name.rpartition("/")[2] not in ROS_OWN
                and name not in ("/rosout", "/parameter_events", "/clock")}
    return out


@pytest.mark.parametrize("shards", [1, 2])
def test_resolved_names_are_the_documented_ones(make_graph, shards):
    """The node-relative names (``~/state``, ``command``, ...) resolve to the names users see:
    one prefix per node (``/simulator/*``), the robots' topics in their namespaces.
    """
    g = make_graph(shards=shards)
    robots = g.scenario.robots
    prefixes = [f"/shard_{k}" for k in range(shards)] if shards > 1 else [""]
    want = {}
    for k, P in enumerate(prefixes):
        want[g.sims[k]] = {
            ("pub", f"{P}/simulator/state"), ("pub", f"{P}/simulator/trajectory"),
            ("pub", f"{P}/simulator/status"), ("sub", f"{P}/learner/batch"),
            ("sub", "/learner/run"), ("srv", f"{P}/simulator/run_batch"),
            ("srv", f"{P}/simulator/reset")} | {
            x for r in robots for x in (("pub", f"{P}/{r}/pose"), ("pub", f"{P}/{r}/path"),
                                        ("sub", f"{P}/{r}/command"))}
        for r, ctrl in g.shard_controllers[k].items():
            want[ctrl] = {
                ("pub", f"{P}/{r}/command"), ("pub", f"{P}/{r}/block"),
                ("pub", f"{P}/{r}/status"), ("pub", f"{P}/{r}/cmd_vel"),
                ("sub", f"{P}/{r}/feedforward"), ("sub", f"{P}/{r}/restore"),
                ("sub", f"{P}/learner/update"), ("sub", f"{P}/simulator/state"),
                ("sub", "/learner/run")}
    want[g.learner] = {("pub", f"/learner/{t}") for t in ("progress", "cost", "robustness",
                                                          "lam", "run")} | {
        x for P in prefixes for x in (
            ("pub", f"{P}/learner/batch"), ("sub", f"{P}/simulator/trajectory"),
            ("sub", f"{P}/simulator/status"), ("cli", f"{P}/simulator/run_batch"),
            ("cli", f"{P}/simulator/reset"))} | {
        x for P in prefixes for r in robots for x in (("pub", f"{P}/{r}/feedforward"),
                                                      ("sub", f"{P}/{r}/status"))}
    deadline = time.monotonic() + 20                 # the graph cache fills by discovery
    while any(names_of(n) != w for n, w in want.items()) and time.monotonic() < deadline:
        g.executor.spin_once(timeout_sec=0.1)
    for node, names in want.items():
        assert names_of(node) == names, node.get_fully_qualified_name()
    for k, sim in enumerate(g.sims):
        published = sim.get_publisher_names_and_types_by_node("simulator", sim.get_namespace())
        assert (("/clock", ["rosgraph_msgs/msg/Clock"]) in published) == (k == 0)


def test_a_controller_given_its_robot_outside_the_robots_namespace(context):
    """Check ``-p robot:=robot2`` in the root namespace (or a shard's).

    The robot's topics are still ``P/robot2/*``, as before the names became relative.
    """
    for ns, P in (("/", ""), ("/shard_1", "/shard_1")):
        ctrl = ControllerNode(context=context, namespace=ns,
                              parameter_overrides=[P_("robot", "robot2")])
        try:
            assert ctrl.robot == "robot2" and ctrl.prefix == P
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(ctrl)
            topics = ("command", "block", "status", "cmd_vel")
            want = {("pub", f"{P}/robot2/{t}") for t in topics} | {
                ("sub", f"{P}/robot2/feedforward"), ("sub", f"{P}/robot2/restore"),
                ("sub", f"{P}/learner/update"), ("sub", f"{P}/simulator/state"),
                ("sub", "/learner/run")}
            deadline = time.monotonic() + 10
            while names_of(ctrl) != want and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
            assert names_of(ctrl) == want
            executor.shutdown()
        finally:
            ctrl.destroy_node()


# ----- (1) the graph reproduces stl-pi2 train -------------------------------------------------
def test_training_through_the_graph_equals_train(make_graph, config_dir, tmp_path):
    g = make_graph(learner=[P("iterations", 2), P("samples", 8)])
    ears = Listener(g)
    g.spin_until(lambda: g.learner.done, timeout=240)
    assert g.learner.status == "finished", g.learner.error
    reference = stl_pi2_ros.train(g.scenario, seed=SEED, iterations=2, samples=8)
    assert_same_training(g.learner.trainer.result(), reference)

    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "finished" and len(summary["history"]) == 3
    for name in summary["episodes"]:
        scene, episode = read_episode(tmp_path / "run" / "episodes" / name)
        assert episode.x.shape == (g.scenario.T + 1, g.scenario.n)
    assert sum(g.sim.dropped.values()) == 0
    # sim time never goes backwards; cmd_vel is stamped with it, in the world frame

    def finished():
        return [e["batch"] for e in ears.status if e["event"] == "batch_finished"]

    g.spin_until(lambda: ears.cmd_vel and ears.clock and len(finished()) == 3, timeout=5)
    ns = [c.clock.sec * 10 ** 9 + c.clock.nanosec for c in ears.clock]
    assert ns == sorted(ns) and ns[-1] > 0
    assert ears.cmd_vel[0].header.frame_id == "world"
    stamps = [v.header.stamp.sec * 10 ** 9 + v.header.stamp.nanosec for v in ears.cmd_vel]
    assert stamps == sorted(stamps)
    assert finished() == [1, 2, 3]
    # the display rollout is the batch's mean row: its last pose is the final x_T of robot1
    g.spin_until(lambda: ears.pose and ears.pose[-1].header.stamp == ears.clock[-1].clock,
                 timeout=5)
    last = ears.pose[-1]
    x_T = g.learner.trainer.trajectory[0][-1]
    assert (last.pose.position.x, last.pose.position.y) == (x_T[0], x_T[1])
    q = last.pose.orientation
    assert last.header.frame_id == "world" and abs(q.z ** 2 + q.w ** 2 - 1.0) < 1e-12


def test_an_unwatched_batch_builds_no_display_messages(make_graph):
    """Without a subscriber on the poses, paths and cmd_vel, the lockstep builds none of them
    (they cost the simulator ~10 % of a step), and the training is the same.
    """
    g = make_graph(learner=[P("iterations", 1), P("samples", 4)])
    g.spin_until(lambda: g.learner.done, timeout=240)
    assert g.learner.status == "finished", g.learner.error
    assert not g.sim._watched and all(not poses for poses in g.sim._track.poses)
    assert not any(c._vel_watched for c in g.controllers.values())
    reference = stl_pi2_ros.train(g.scenario, seed=SEED, iterations=1, samples=4)
    assert_same_training(g.learner.trainer.result(), reference)


# ----- (2) stray messages are dropped ---------------------------------------------------------
def test_stale_duplicate_and_foreign_messages_are_dropped(make_graph):
    g = make_graph(learner=[P("iterations", 1), P("samples", 8)])
    node = g.add(rclpy.create_node("intruder", context=g.context))
    pub = node.create_publisher(Float64MultiArray, "/robot1/command", LOCKSTEP_QOS)
    state_pub = node.create_publisher(Float64MultiArray, TOPIC_STATE, LOCKSTEP_QOS)
    sent = {"commands": 0, "states": 0}

    def garbage(B):
        return np.full((B, 2), 1e3)

    def on_state(msg):
        h, x = decode(State, msg)
        if h.batch == 1 and h.step == 5 and not sent["commands"]:
            B = x.shape[0]
            mine = Command(run=h.run, batch=h.batch, epoch=h.epoch, step=h.step, robot=0)
            for header in (replace(mine, run=h.run + 1), replace(mine, step=4)):  # foreign, stale
                pub.publish(to_msg(*encode(header, garbage(B))))
                sent["commands"] += 1
            stale = replace(h, step=2)                                      # a stale state
            state_pub.publish(to_msg(*encode(stale, x * 0 + 1e3)))
            sent["states"] += 1

    def on_command(msg):
        h, u = decode(Command, msg)
        if h.batch == 1 and h.step == 5 and u[0, 0] != 1e3 and sent["commands"] == 2:
            pub.publish(to_msg(*encode(h, garbage(u.shape[0]))))  # robot1 again (duplicate)
            sent["commands"] += 1

    node.create_subscription(Float64MultiArray, TOPIC_STATE, on_state, LOCKSTEP_QOS)
    node.create_subscription(Float64MultiArray, "/robot1/command", on_command, LOCKSTEP_QOS)
    g.spin_until(lambda: g.learner.done, timeout=240)
    assert g.learner.status == "finished", g.learner.error
    assert sent == {"commands": 3, "states": 1}
    d = g.sim.dropped
    assert d["foreign"] == 1 and d["stale"] + d["duplicate"] == 2 and d["unexpected"] == 0
    for c in g.controllers.values():
        assert c.state.counts["stale"] == 1
    reference = stl_pi2_ros.train(g.scenario, seed=SEED, iterations=1, samples=8)
    assert_same_training(g.learner.trainer.result(), reference)


# ----- (3) a missing controller ---------------------------------------------------------------
def test_a_controller_lost_mid_run_stops_the_run_cleanly(make_graph, tmp_path):
    g = make_graph(learner=[P("iterations", 3), P("samples", 8), P("max_retries", 1)],
                   simulator=[P("step_timeout", 0.5)])
    ears = Listener(g)
    g.spin_until(lambda: len(g.learner.trainer.history) >= 1, timeout=120)
    g.remove(g.controllers.pop("robot3"))
    g.spin_until(lambda: g.learner.done, timeout=60)
    learner = g.learner
    assert learner.status == "failed"
    assert "robot3" in learner.error and "robot1" not in learner.error
    assert "giving up" in learner.error and "try 2" in learner.error

    def timeouts():
        return [e for e in ears.status if e["event"] == "timeout"]

    g.spin_until(lambda: len(timeouts()) == 2, timeout=5)
    assert all(e["missing"] == ["robot3"] for e in timeouts())
    assert [e["attempt"] for e in timeouts()] == [0, 1]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert len(summary["history"]) == len(learner.trainer.history) >= 1
    assert summary["episodes"]
    for name in summary["episodes"]:
        read_episode(tmp_path / "run" / "episodes" / name)       # complete and readable
    assert (tmp_path / "run" / "theta.npz").is_file()


def test_a_controller_missing_at_startup_is_named(make_graph, tmp_path):
    g = make_graph(robots=["robot1", "robot2"], learner=[P("startup_timeout", 1.0)])
    g.spin_until(lambda: g.learner.done, timeout=20)
    assert g.learner.status == "failed"
    assert "startup timeout" in g.learner.error and "robot3" in g.learner.error
    assert "robot1" not in g.learner.error
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "failed"
    assert g.learner.finished.done() and g.learner.finished.result() == "failed"


# ----- (4) parameters -------------------------------------------------------------------------
@pytest.mark.parametrize("cls, overrides, words", [
    (ControllerNode, [P("robot", "robot9")], ["robot9", "robot1"]),
    (ControllerNode, [P("scenario", "/no/such/file.yaml")], ["scenario", "no such"]),
    # numeric bounds are the descriptors' ranges: rclpy's words
    (SimulatorNode, [P("step_timeout", -1.0)], ["step_timeout", "out of range", "Min: 0.001"]),
    (SimulatorNode, [P("clock_every", 0)], ["clock_every", "out of range", "Min: 1"]),
    (LearnerNode, [P("base_law", "pid")], ["base_law", "ppc"]),
    (LearnerNode, [P("iterations", 0)], ["iterations", "out of range", "Min: 1"]),
    (LearnerNode, [P("batch_timeout", 0.0)], ["batch_timeout", "out of range"]),
    (LearnerNode, [P("seed", 2 ** 53)], ["seed", "out of range", f"Max: {2 ** 53 - 1}"]),
    (LearnerNode, [P("learning", "swarm")], ["learning", "central", "robots"]),
])
def test_invalid_parameters_are_refused_at_startup(context, tmp_path, cls, overrides, words):
    with pytest.raises(InvalidParameterValueException) as info:
        cls(context=context, parameter_overrides=[P("out_dir", str(tmp_path)), *overrides]
            if cls is LearnerNode else overrides)
    for word in words:
        assert word in str(info.value)


def test_an_int_for_a_double_parameter_is_refused(context):
    with pytest.raises(InvalidParameterTypeException):
        SimulatorNode(context=context, parameter_overrides=[P("step_timeout", 5)])


def test_invalid_parameters_are_refused_at_run_time(context, config_dir, tmp_path):
    sim = SimulatorNode(context=context)
    learner = LearnerNode(context=context, parameter_overrides=[P("out_dir", str(tmp_path))])
    ctrl = ControllerNode(context=context, namespace="robot2")
    try:
        assert ctrl.robot == "robot2" and ctrl.index == 1           # from the namespace
        bad, good = sim.set_parameters([P("step_timeout", -2.0)])[0], \
            sim.set_parameters([P("step_timeout", 0.75)])[0]
        assert not bad.successful and "step_timeout" in bad.reason and "out of range" in bad.reason
        assert good.successful and sim.watchdog.timeout == 0.75
        ro = sim.set_parameters([P("scenario", str(config_dir / "navigation.yaml"))])[0]
        assert not ro.successful and ro.reason                      # read-only
        r = learner.set_parameters([P("max_retries", -1)])[0]
        assert not r.successful and "max_retries" in r.reason
        assert learner.set_parameters([P("max_retries", 5)])[0].successful
        assert learner.book.max_retries == 5
        r = ctrl.set_parameters([P("display_every", -3)])[0]
        assert not r.successful and "display_every" in r.reason
        assert sim.get_parameter("step_timeout").value == 0.75
        assert learner.get_parameter("iterations").value == 50        # the scenario's K
    finally:
        for n in (sim, learner, ctrl):
            n.destroy_node()


def test_parameter_ranges_are_in_the_descriptors(context, tmp_path):
    """``ros2 param describe`` shows the bounds: IntegerRange/FloatingPointRange, which rclpy
    enforces (see the refusals above).
    """
    sim = SimulatorNode(context=context)
    learner = LearnerNode(context=context, parameter_overrides=[P("out_dir", str(tmp_path))])
    ctrl = ControllerNode(context=context, namespace="robot1")
    try:
        def bounds(node, name):
            d = node.describe_parameter(name)
            r = (d.integer_range or d.floating_point_range)[0]
            return type(r).__name__, r.from_value, r.to_value
        big = 2 ** 63 - 1
        assert bounds(sim, "step_timeout") == ("FloatingPointRange", 1e-3, math.inf)
        assert bounds(sim, "clock_every") == ("IntegerRange", 1, big)
        assert bounds(ctrl, "display_every") == ("IntegerRange", 0, big)
        assert bounds(learner, "seed") == ("IntegerRange", 0, 2 ** 53 - 1)
        assert bounds(learner, "samples") == ("IntegerRange", 2, big)
        assert bounds(learner, "record_every") == ("IntegerRange", -1, big)
        assert bounds(learner, "run_id") == ("IntegerRange", 0, 2 ** 31 - 1)
        assert bounds(learner, "deploy_pause") == ("FloatingPointRange", 0.0, math.inf)
        d = learner.describe_parameter("iterations")
        assert d.read_only and d.additional_constraints == ">= 1; read-only"
        assert learner.describe_parameter("batch_timeout").additional_constraints == \
            ">= 0.001; may be changed at run time"
        assert not learner.describe_parameter("learning").integer_range
    finally:
        for n in (sim, learner, ctrl):
            n.destroy_node()


def test_learner_takes_the_method_from_the_scenario_unless_given(context, config_dir, tmp_path):
    """One source of truth (issue 9): only explicit parameters differ from the scenario."""
    learner = LearnerNode(context=context, parameter_overrides=[
        P("scenario", str(config_dir / "navigation_noisy.yaml")), P("out_dir", str(tmp_path)),
        P("samples", 6)])
    try:
        assert learner.trainer.K == 50 and learner.trainer.config.samples == 6
        assert learner.recorder.every == 10                         # the scenario's recording
        settings = json.loads((tmp_path / "summary.json").read_text())["settings"]
        assert settings["samples"] == {"value": 6, "from": "parameter"}
        assert settings["iterations"] == {"value": 50, "from": "scenario"}
        assert settings["record_every"] == {"value": 10, "from": "scenario"}
        assert settings["seed"] == {"value": 0, "from": "default"}
    finally:
        learner.destroy_node()


# ----- (5) learning on the robots, shards ------------------------------------------------------
def test_learning_on_the_robots_equals_train_with_per_robot_covariances(make_graph, tmp_path):
    g = make_graph(learning="robots", learner=[P("iterations", 2), P("samples", 8)])
    g.spin_until(lambda: g.learner.done, timeout=240)
    assert g.learner.status == "finished", g.learner.error
    reference = stl_pi2_ros.train(g.scenario, seed=SEED, iterations=2, samples=8,
                                  cov_structure="per_robot")
    assert_same_training(g.learner.trainer.result(), reference)
    run = tmp_path / "run"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["learning"] == "robots" and summary["shards"] == 1
    assert summary["pi2"]["cov_structure"] == "per_robot"
    saved = np.load(run / "theta.npz")
    np.testing.assert_array_equal(saved["theta"], reference.theta)
    assert int(saved["updates"]) == 2
    for c in g.controllers.values():           # each robot holds its own part of theta
        cols = slice(2 * c.index, 2 * c.index + 2)
        np.testing.assert_array_equal(c.learner.block.theta, reference.theta[:, cols])


@pytest.mark.parametrize("scenario, learning", [("navigation_noisy.yaml", "central"),
                                                ("consensus.yaml", "robots")])
def test_two_shards_give_the_training_of_one(make_graph, tmp_path, scenario, learning):
    g = make_graph(scenario=scenario, shards=2, learning=learning,
                   learner=[P("iterations", 2), P("samples", 7)])
    g.spin_until(lambda: g.learner.done, timeout=240)
    assert g.learner.status == "finished", g.learner.error
    reference = stl_pi2_ros.train(
        g.scenario, seed=SEED, iterations=2, samples=7,
        cov_structure="per_robot" if learning == "robots" else None)
    assert_same_training(g.learner.trainer.result(), reference)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["shards"] == 2 and summary["learning"] == learning
    # both simulators worked: rows 0..3 on shard 0 and 4..7 on shard 1 of every training batch
    assert all(s.epoch == 2 for s in g.sims[1:]) and g.sims[0].epoch == 3


@pytest.mark.parametrize("scenario, learning, shards", [("navigation_deploy.yaml", "central", 2),
                                                        ("consensus_deploy.yaml", "robots", 1)])
def test_deployment_training_through_the_graph_equals_train(make_graph, config_dir, tmp_path,
                                                            scenario, learning, shards):
    """train_under: deployment through the graph: each row's start and noise and the latency
    (the simulator shows the controllers each state d steps late) give train's bits.
    """
    path = config_dir / scenario
    if learning == "robots":            # risk.draws > 1 needs learning: central
        # consensus_deploy ships train_under: nominal (docs/robustness.md): trained here under
        # its conditions
        path = tmp_path / scenario
        text = re.sub(r"risk: \{draws: \d+", "risk: {draws: 1",
                      (config_dir / scenario).read_text())
        if not re.search(r"^ +train_under:", text, flags=re.M):
            text = text.replace("  cov_center: new\n",
                                "  cov_center: new\n  train_under: deployment\n")
        path.write_text(text)
    g = make_graph(scenario=str(path), shards=shards, learning=learning,
                   learner=[P("iterations", 2), P("samples", 4)])
    g.spin_until(lambda: g.learner.done, timeout=400)
    assert g.learner.status == "finished", g.learner.error
    assert g.learner.trainer.conditions is not None
    reference = stl_pi2_ros.train(
        g.scenario, seed=SEED, iterations=2, samples=4,
        cov_structure="per_robot" if learning == "robots" else None)
    assert_same_training(g.learner.trainer.result(), reference)


def test_a_controller_lost_on_a_shard_with_learning_on_the_robots(make_graph, tmp_path):
    g = make_graph(shards=2, learning="robots",
                   learner=[P("iterations", 3), P("samples", 8), P("max_retries", 1),
                            P("report_timeout", 0.5)],
                   simulator=[P("step_timeout", 0.5)])
    g.spin_until(lambda: len(g.learner.trainer.history) >= 1, timeout=120)
    g.remove(g.shard_controllers[1].pop("robot3"))
    g.spin_until(lambda: g.learner.done, timeout=60)
    learner = g.learner
    assert learner.status == "failed"
    assert "robot3" in learner.error and "giving up" in learner.error
    assert "shard 1" in learner.error
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["episodes"]
    for name in summary["episodes"]:
        read_episode(tmp_path / "run" / "episodes" / name)


def test_a_controller_of_another_scenario_refuses_naming_both_files(context, config_dir,
                                                                    tmp_path):
    g = Graph(context, config_dir, tmp_path / "run", robots=["robot2", "robot3"],
              learner=[P("iterations", 1), P("samples", 4)])
    try:
        other = g.add(ControllerNode(context=context, namespace="robot1", parameter_overrides=[
            P("scenario", str(config_dir / "navigation.yaml"))]))
        g.spin_until(lambda: g.learner.done, timeout=60)
        assert g.learner.status == "failed"
        err = g.learner.error
        assert "robot1 refused" in err and "navigation.yaml" in err and "consensus.yaml" in err
        assert other.refused >= 1 and other.answered == 0
    finally:
        g.close()


def test_learning_robots_refuses_an_explicit_full_covariance(context, tmp_path, config_dir):
    text = (config_dir / "consensus.yaml").read_text()
    assert "cov_structure" not in text
    path = tmp_path / "full.yaml"
    path.write_text(text.replace("pi2:", "pi2:\n  cov_structure: full", 1))
    with pytest.raises(ParameterException) as info:
        LearnerNode(context=context, parameter_overrides=[
            P("scenario", str(path)), P("learning", "robots"), P("out_dir", str(tmp_path))])
    assert "cov_structure" in str(info.value) and "explicitly" in str(info.value)

"""What the deployment nodes share: the run directory, pose inputs, the start topic, QoS.

The logic lives in ``stl_pi2_ros.deploy`` (no rclpy); this module converts the standard
messages to its plain values:

* poses: ``geometry_msgs/PoseStamped`` or ``nav_msgs/Odometry`` (``<robot>.pose_type``), to
  ``(x, y, yaw, stamp_ns, frame_id)``, checked by ``deploy.PoseFilter`` (its parameters:
  ``declare_pose_filter``);
* the start: ``std_msgs/Header`` on ``/deploy/start`` (latched), whose ``stamp`` is ``t_0``;
* readiness: ``std_msgs/Header`` on ``/deploy/ready`` (latched per publisher), ``frame_id``
  the participant (a controller's robot, or ``monitor``), sent once by each node when it hears
  every topic it needs (``ReadyAnnouncer``); the plant starts when all have (``StartGate``);
* inputs: ``geometry_msgs/Vector3Stamped`` on ``/<robot>/policy_input``, the input ``u_{i,t}``
  of each command (``x, y``, world frame), stamped with its step, for the monitor's cost;
* the monitor's acknowledgement of a lockstep step: ``std_msgs/Header`` on ``/monitor/ack``,
  ``stamp`` the step's time (the replanner's on ``/deploy/replanner_ack``);
* plans: ``std_msgs/Float64MultiArray`` on ``/deploy/plan`` (latched), the
  ``graph.protocol.PlanHeader`` encoding of ``deploy.replan.Plan`` (``plan_message``,
  ``plan_of``); each controller's ``/<robot>/plan_stats`` at the horizon (JSON).
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from std_msgs.msg import Header

from ..deploy.names import (  # noqa: F401 (re-exported: the names live in deploy/names.py)
    CONTROLLER_OUTPUTS,
    DELAYED_LEAF,
    INPUT_LEAF,
    MONITOR_NAMES,
    PLAN_STATS_LEAF,
    POSE_LEAVES,
    REPLANNER,
    SERVICE_START,
    TOPIC_ACK,
    TOPIC_PLAN,
    TOPIC_READY,
    TOPIC_REPLANNER_ACK,
    TOPIC_ROBUSTNESS,
    TOPIC_START,
    TOPIC_VERDICT,
    controller_remaps,
    monitor_remaps,
)
from ..deploy.pose_filter import WORLD_FRAME, PoseFilter
from ..deploy.replan import Plan
from ..deploy.run import load_run
from ..deploy.sampler import SAMPLE_GRACE
from ..deploy.unicycle import yaw_of_quaternion
from ..errors import ConfigError
from ..graph.protocol import PlanHeader, encode
from .common import LATCHED_QOS, Range, decode, stamp, to_msg

#: The frame of every pose and command of the world (all robots in one frame), by default.
FRAME = WORLD_FRAME

#: /deploy/start and /monitor/verdict: the latest one, also for late joiners.
START_QOS = LATCHED_QOS
#: Velocity commands: ROS's default (reliable, volatile, depth 10).
CMD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
#: Inputs and acknowledgements: every one is kept until read (the monitor's cost needs them
#: all; the plant must not miss an acknowledgement).
KEEP_ALL_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
#: /deploy/ready: latched per publisher; the reader keeps one per participant.
READY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
READY_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=256,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Plans: latched (the latest one, for late joiners), reliable.
PLAN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Poses: reliable (a lockstep plant must not lose one) or best effort (many robot drivers).
POSE_QOS = {"reliable": CMD_QOS, "best_effort": qos_profile_sensor_data}
POSE_TYPES = {"pose": (PoseStamped, POSE_LEAVES["pose"]),
              "odom": (Odometry, POSE_LEAVES["odom"])}


def time_ns(msg_time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return msg_time.sec * 1_000_000_000 + msg_time.nanosec


def start_message(t0_ns: int) -> Header:
    return Header(stamp=stamp(t0_ns), frame_id=FRAME)


def pose_of(msg) -> tuple[float, float, float, int, str]:
    """``(x, y, yaw, stamp_ns, frame_id)`` of a ``PoseStamped`` or an ``Odometry``."""
    pose = msg.pose.pose if isinstance(msg, Odometry) else msg.pose
    q = pose.orientation
    return (pose.position.x, pose.position.y, yaw_of_quaternion(q.x, q.y, q.z, q.w),
            time_ns(msg.header.stamp), msg.header.frame_id)


class RunCache:
    """Loads a run directory once (the parameter check and the node use the same object)."""

    def __init__(self):
        self._loaded = {}

    def check(self, value) -> str | None:
        try:
            self.get(value)
        except (ConfigError, OSError) as e:
            # the parameter check names the parameter and the value already
            return str(e).removeprefix(f"run_dir = {str(value)!r}: ")
        return None

    def get(self, value):
        if not value:
            raise ConfigError("expected the run directory of a trained policy "
                              "(e.g. runs/consensus-ppc-s0)")
        got = self._loaded.get(value)
        if got is None:
            got = load_run(value)
            self._loaded[value] = got
        return got


def declare_run(params):
    """Declare the read-only ``run_dir`` parameter; return its ``DeployedRun`` (refused if bad)."""
    runs = RunCache()
    value = params.declare("run_dir", "", "Run directory of 'stl-pi2 train' (scenario.yaml, "
                           "summary.json, theta.npz): the policy and its scenario",
                           check=runs.check)
    return runs.get(value)


def declare_pose_inputs(params, robots) -> dict[str, tuple[type, str]]:
    """``<robot>.pose_type`` (``pose`` or ``odom``) for each robot; ``{robot: (type, topic)}``.

    The topic is ``/<robot>/pose`` for ``PoseStamped`` and ``/<robot>/odom`` for
    ``Odometry``; remap it to the robot's own (``-r /robot1/odom:=/tb3_0/odom``).
    """
    def check(value):
        return None if value in POSE_TYPES else f"expected one of {sorted(POSE_TYPES)}"

    out = {}
    for r in robots:
        kind = params.declare(f"{r}.pose_type", "pose",
                              f"Pose message of {r}: 'pose' (geometry_msgs/PoseStamped on "
                              f"/{r}/pose) or 'odom' (nav_msgs/Odometry on /{r}/odom)",
                              check=check)
        msg_type, leaf = POSE_TYPES[kind]
        out[r] = (msg_type, f"/{r}/{leaf}")
    return out


def declare_sample_grace(params) -> float:
    """``sample_grace``: real time, the seconds a step's sample waits for a late pose."""
    return params.declare(
        "sample_grace", SAMPLE_GRACE, "Real time: seconds past a step's end that its sample "
        "waits for a pose still missing before an older one stands in (held_samples); "
        "rounded up to whole steps", bounds=NON_NEGATIVE)


def declare_pose_qos(params):
    def check(value):
        return None if value in POSE_QOS else f"expected one of {sorted(POSE_QOS)}"

    return POSE_QOS[params.declare(
        "pose_reliability", "reliable", "QoS reliability of the pose subscriptions: "
        "'reliable' or 'best_effort' (matches either kind of publisher)", check=check)]


def declare_pose_filter(params, robots, topics, max_linear: float) -> PoseFilter:
    """``world_frame``, ``jump_tolerance``, ``future_tolerance``: the ``PoseFilter`` of a node
    (``max_linear``, the robots' top speed, is the node's own parameter).
    """
    world = params.declare("world_frame", FRAME, "The scenario's world frame: poses in any "
                           "other frame_id are rejected", check=non_empty)
    jump = params.declare("jump_tolerance", 0.1, "Metres a pose may lie beyond max_linear "
                          "times the time since the last accepted pose before it is rejected "
                          "as a jump", bounds=NON_NEGATIVE)
    future = params.declare("future_tolerance", 0.5, "Seconds a pose's stamp may lead the "
                            "node's clock before it is rejected", bounds=NON_NEGATIVE)
    return PoseFilter(robots, world_frame=world, max_linear=max_linear, jump_tolerance=jump,
                      future_tolerance=future, topics=topics)


def warn_rejections(node, rejections) -> None:
    """Warn once per reason and robot (``Rejection.first``); the rest is counted."""
    for r in rejections:
        if r.first:
            node.get_logger().warn(r.message)


class ReadyAnnouncer:
    """Publishes ``/deploy/ready`` (``frame_id`` = ``name``) once, when every subscription in
    ``subscriptions`` has a publisher, every ``(publisher, n)`` of ``publishers`` has at least
    ``n`` matched subscriptions and, on sim time, the clock has started (checked on a
    wall-clock timer; see ``deploy.barrier``).

    ``publishers``: a reliable writer delivers only to the readers it has matched, so an input
    published before the monitor (or the replanner) matched it is lost to them: a controller
    configured by hand just before the start lost its step-0 input that way, and the lockstep
    plant then waited for the monitor forever.
    """

    def __init__(self, node, name: str, subscriptions, period: float = 0.05, publishers=()):
        from .common import steady_clock
        self.node = node
        self.name = name
        self.subscriptions = list(subscriptions)
        self.publishers = list(publishers)
        self.sent = False
        self._pub = node.create_publisher(Header, TOPIC_READY, READY_QOS)
        self._timer = node.create_timer(period, self._check, clock=steady_clock())

    def _check(self) -> None:
        if self.sent:
            return
        if not all(sub.get_publisher_count() > 0 for sub in self.subscriptions):
            return
        if not all(pub.get_subscription_count() >= n for pub, n in self.publishers):
            return
        now = self.node.get_clock().now().nanoseconds
        if self.node.get_parameter("use_sim_time").value and now == 0:
            return                                  # no /clock yet
        self._pub.publish(Header(stamp=stamp(now), frame_id=self.name))
        self.sent = True
        self.node.destroy_timer(self._timer)

    def cancel(self) -> None:
        if not self.sent:
            self.node.destroy_timer(self._timer)
        self.node.destroy_publisher(self._pub)


def subscribe_poses(node, inputs: dict[str, tuple[type, str]], robots, callback, qos) -> list:
    """Subscribe to the poses of ``robots``; ``callback(robot, x, y, yaw, stamp_ns, frame_id)``."""
    subs = []
    for r in robots:
        msg_type, topic = inputs[r]
        subs.append(node.create_subscription(
            msg_type, topic, lambda msg, r=r: callback(r, *pose_of(msg)), qos))
    return subs


def whole_steps(dt: float) -> "callable":
    """A parameter check: seconds that are a whole number of steps ``dt`` (a latency)."""
    from ..deploy.plant import latency_steps

    def check(value):
        try:
            latency_steps(value, dt)
        except ValueError as e:
            return str(e).split(": ", 1)[1]
        return None
    return check


def one_of(options) -> "callable":
    def check(value):
        return None if value in options else f"expected one of {list(options)}"
    return check


#: Bounds of the deploy nodes' numeric parameters, as ranges in their descriptors (``ros2
#: param describe`` shows them, rclpy enforces them). A range is inclusive, so "> 0" is
#: ">= 1e-9": no speed, distance or time below a nanometre or nanosecond means anything here.
POSITIVE = Range(1e-9)
NON_NEGATIVE = Range(0.0)


def non_empty(value) -> str | None:
    return None if value else "expected a non-empty name"


class StepTimer:
    """A timer every ``dt`` of the node's clock, in phase with the start ``t_0``.

    ``start_at(t0_ns)`` waits with a one-shot timer until ``t_0`` if it lies ahead, then ticks
    every ``dt`` (and once at once), so that the ticks fall just after ``t_0 + k dt``, where
    ``floor`` gives step ``k``; a new start replaces the old timers.
    """

    def __init__(self, node, dt: float, callback):
        self.node = node
        self.dt = dt
        self.callback = callback
        self._timer = None
        self._align = None

    def start_at(self, t0_ns: int) -> None:
        self.cancel()
        delay = (t0_ns - self.node.get_clock().now().nanoseconds) / 1e9
        if delay > 0:
            self._align = self.node.create_timer(delay, self._aligned)
        else:
            self._begin()

    def cancel(self) -> None:
        for t in (self._timer, self._align):
            if t is not None:
                self.node.destroy_timer(t)
        self._timer = self._align = None

    def _aligned(self) -> None:
        self.node.destroy_timer(self._align)
        self._align = None
        self._begin()

    def _begin(self) -> None:
        self._timer = self.node.create_timer(self.dt, self.callback)
        self.callback()


# ----- plans ---------------------------------------------------------------------------------
def plan_message(plan, fingerprint: int):
    """The ``Float64MultiArray`` of a ``deploy.replan.Plan`` (``graph.protocol.PlanHeader``)."""
    header = PlanHeader(plan_id=int(plan.plan_id), first_step=int(plan.first_step),
                        pose_step=int(plan.pose_step),
                        stamp_sec=int(plan.stamp_ns) // 1_000_000_000,
                        stamp_nanosec=int(plan.stamp_ns) % 1_000_000_000,
                        fingerprint=int(fingerprint))
    return to_msg(*encode(header, plan.kff))


def plan_of(msg, fingerprint: int):
    """``(Plan, None)`` of a ``/deploy/plan`` message, or ``(None, reason)`` (malformed, or
    another scenario's: ``fingerprint`` differs).
    """
    h, payload = decode(PlanHeader, msg)
    if h is None:
        return None, payload
    if h.fingerprint != fingerprint:
        return None, (f"plan {h.plan_id} is for another scenario (fingerprint "
                      f"{h.fingerprint}, mine {fingerprint})")
    return Plan(h.plan_id, h.first_step, np.array(payload), pose_step=h.pose_step,
                stamp_ns=h.stamp_sec * 1_000_000_000 + h.stamp_nanosec), None

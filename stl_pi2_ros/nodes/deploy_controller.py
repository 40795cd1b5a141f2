"""The controller's deploy mode: one robot driven by the learned policy on standard topics.

Subscribes to the poses of the robots its subtasks involve (``/<robot>/pose``,
``geometry_msgs/PoseStamped``, or ``/<robot>/odom``, ``nav_msgs/Odometry``: parameter
``<robot>.pose_type``; remap the topics to the robots' own) and to ``/deploy/start``
(``std_msgs/Header``, latched: ``stamp`` is the shared ``t_0``). Publishes
``/<robot>/cmd_vel`` (``geometry_msgs/TwistStamped``, or ``Twist`` with
``cmd_stamped: false``) once per ``dt`` of the node's clock (sim time or wall time), stamped
``t_0 + k dt``: ``sat(u_hat(x, t) + k_t)`` (plus the drift ``f_i(x)`` with ``add_drift``) as
``linear.x/y`` (holonomic) or ``linear.x, angular.z`` (unicycle), zero after the horizon and
whenever a needed pose is stale (with a warning naming the robot and the topic).

The decisions are ``deploy.ControllerCore``'s; this node converts messages and keeps time.
"""

from __future__ import annotations

from geometry_msgs.msg import Twist, TwistStamped
from rclpy.node import Node
from std_msgs.msg import Header

from ..deploy.controller import CMD_FRAMES, CMD_MODES, CommandSettings, ControllerCore
from .common import CheckedParameters, declare_executor, spin_node, stamp
from .deploy_common import (
    CMD_QOS,
    FRAME,
    START_QOS,
    StepTimer,
    TOPIC_START,
    declare_pose_inputs,
    declare_pose_qos,
    declare_run,
    one_of,
    positive_number,
    subscribe_poses,
    time_ns,
)


class DeployControllerNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``.

    Attributes for inspection (and tests): ``core`` (the ``ControllerCore``), ``robot``,
    ``published`` (commands sent).
    """

    def __init__(self, node_name: str = "deploy_controller", **kwargs):
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            self.destroy_node()
            raise

    def _setup(self) -> None:
        params = CheckedParameters(self)
        run = declare_run(params)
        declare_executor(params)
        s = run.scenario
        robots = list(s.robots)
        from_ns = self.get_namespace().strip("/")

        def check_robot(value):
            if (value or from_ns) in robots:
                return None
            if not value:
                return (f"no robot given and the namespace {self.get_namespace()!r} is not one "
                        f"of the run's robots {robots}")
            return f"not one of the robots {robots} of scenario {s.name}"

        self.robot = params.declare(
            "robot", "", "Robot this controller drives (one of the run's robots); empty: the "
            "node's namespace", check=check_robot) or from_ns
        settings = CommandSettings(
            cmd_mode=params.declare("cmd_mode", "holonomic", "holonomic: linear.x/y; unicycle: "
                                    "linear.x and angular.z of the look-ahead transformation",
                                    check=one_of(CMD_MODES)),
            look_ahead=params.declare("look_ahead", 0.1, "Unicycle: distance l (m) of the "
                                      "point ahead of the axle that follows the policy",
                                      check=positive_number),
            max_linear=params.declare("max_linear", 1.0, "Unicycle: speed limit |v| (m/s)",
                                      check=positive_number),
            max_angular=params.declare("max_angular", 4.0, "Unicycle: turn-rate limit "
                                       "|omega| (rad/s)", check=positive_number),
            cmd_frame=params.declare("cmd_frame", "body", "Holonomic: frame of linear.x/y, "
                                     "body (the robot's, REP 103) or world",
                                     check=one_of(CMD_FRAMES)))
        add_drift = params.declare(
            "add_drift", True, "Send f_i(x) + u_i, the consensus drift included (true: a robot "
            "that moves with the velocity it is sent), or u_i alone (false: a plant that adds "
            "the coupling itself, as the project's plant does)")
        self.stamped = params.declare("cmd_stamped", True, "Publish TwistStamped (true) or "
                                      "Twist (false)")
        sync = params.declare("sync", False, "Lockstep with a plant: the command of step k is "
                              "computed when the poses stamped with step k are in")
        inputs = declare_pose_inputs(params, robots)
        pose_qos = declare_pose_qos(params)
        timeout = params.declare("pose_timeout", 0.5, "Seconds of the node's clock after which "
                                 "a pose is stale: the robot stops until fresh poses come",
                                 read_only=False, check=positive_number,
                                 apply=self._set_pose_timeout)

        self.core = ControllerCore(run, self.robot, settings, add_drift=add_drift,
                                   pose_timeout=timeout,
                                   topics={r: inputs[r][1] for r in robots}, sync=sync)
        self.dt = s.dt
        self.published = 0
        msg_type = TwistStamped if self.stamped else Twist
        self._pub = self.create_publisher(msg_type, f"/{self.robot}/cmd_vel", CMD_QOS)
        subscribe_poses(self, inputs, self.core.needed, self._on_pose, pose_qos)
        self.create_subscription(Header, TOPIC_START, self._on_start, START_QOS)
        world = settings.cmd_mode == "holonomic" and settings.cmd_frame == "world"
        self._frame = FRAME if world else "base_link"
        self._ticks = StepTimer(self, self.dt, self._on_tick)
        self.get_logger().info(
            f"{self.robot} of run {run.run_dir} ({s.name}, iteration {run.iteration}): "
            f"{settings.cmd_mode}, add_drift={add_drift}, needs the poses of "
            f"{', '.join(f'{r} ({inputs[r][1]})' for r in self.core.needed)}; waiting for "
            f"{TOPIC_START}")

    def _set_pose_timeout(self, value) -> None:
        core = getattr(self, "core", None)          # also called while it is being declared
        if core is not None:
            core.poses.set_timeout(value)

    # ----- time ------------------------------------------------------------------------------
    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_start(self, msg: Header) -> None:
        t0 = time_ns(msg.stamp)
        if not self.core.on_start(t0):
            return
        self.get_logger().info(f"start at t0 = {t0 / 1e9:.3f} s: {self.core.scenario.T} steps "
                               f"of {self.dt} s")
        self._ticks.start_at(t0)

    def _on_tick(self) -> None:
        self._send(self.core.on_tick(self._now()))

    def _on_pose(self, robot, x, y, yaw, stamp_ns) -> None:
        self._send(self.core.on_pose(robot, x, y, yaw, stamp_ns, self._now()))

    # ----- commands --------------------------------------------------------------------------
    def _send(self, cmd) -> None:
        if cmd is None:
            return
        log = self.get_logger()
        now = self._now()
        for r in cmd.newly_stale:
            log.warn(f"stopping {self.robot}: stale pose of {self.core.poses.describe(r, now)}")
        for r in cmd.fresh_again:
            log.info(f"fresh poses of {r} again: {self.robot} resumes")
        twist = Twist()
        twist.linear.x = float(cmd.linear_x)
        twist.linear.y = float(cmd.linear_y)
        twist.angular.z = float(cmd.angular_z)
        if self.stamped:
            msg = TwistStamped()
            msg.header.stamp = stamp(cmd.stamp_ns)
            msg.header.frame_id = self._frame
            msg.twist = twist
        else:
            msg = twist
        self._pub.publish(msg)
        self.published += 1
        if cmd.mode == "horizon" and self.core.counts["horizon"] == 1:
            log.info(f"horizon reached at step {cmd.step}: {self.robot} stops")


def main(args=None) -> int:
    return spin_node("deploy_controller", DeployControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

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

Every pose passes ``deploy.PoseFilter`` (``world_frame``, ``max_linear``, ``jump_tolerance``,
``future_tolerance``): a rejected pose moves nothing and does not keep the robot's pose fresh;
each reason warns once per robot (docs/faults.md, "Bad poses").

Beside each command it publishes the input it realises on ``/<robot>/policy_input``
(``geometry_msgs/Vector3Stamped``, world frame, stamped like the command): the monitor's cost
is computed from these. It says ``/deploy/ready`` once it hears the poses it needs (and, on sim
time, the clock), which a plant waits for.

It follows a replanner's plans on ``/deploy/plan`` (``deploy_common.plan_of``; through its
core's ``PlanBook``: at step boundaries, a late plan from the current step, its last plan to
the horizon if the replanner stops) and, at the horizon, publishes the plans it applied on
``/<robot>/plan_stats`` (JSON ``{robot, replans, latencies_ms, adopted_steps}``, latched)
for the monitor's verdict. ``wait_for_replanner: true``: ready only once ``/deploy/plan``
has a publisher, and in lockstep step 0 only once the pre-start plan is in
(docs/replanning.md, "ROS").

It is a managed (lifecycle) node, as Nav2's ``controller_server``:

==============  ===========================================================================
transition      what it does
==============  ===========================================================================
``configure``   loads and checks the run directory and the parameters; subscribes (poses,
                start); fails (back to unconfigured, the reason logged) for a bad run
``activate``    starts ``cmd_vel``: commands every step from then on; says ``/deploy/ready``
``deactivate``  sends one zero command and stops commanding (poses are still read)
``cleanup``     releases everything ``configure`` made
==============  ===========================================================================

``autostart: true`` configures and activates it at startup (what ``deploy.launch.py`` does with
``autostart:=true``, the default); otherwise it waits, unconfigured, for
``ros2 lifecycle set /<robot>/deploy_controller configure`` and ``activate``.

Names: the outputs are node-relative, ``~/cmd_vel`` and ``~/policy_input``;
``deploy.launch.py`` remaps them to ``/<robot>/cmd_vel`` and ``/<robot>/policy_input``
(``deploy_common.controller_remaps``).

The decisions are ``deploy.ControllerCore``'s; this node converts messages and keeps time.
"""

from __future__ import annotations

import json

from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from std_msgs.msg import Float64MultiArray, Header, String

from ..deploy.controller import CMD_FRAMES, CMD_MODES, CommandSettings, ControllerCore
from ..graph.protocol import scenario_fingerprint
from .common import CheckedParameters, declare_executor, spin_node, stamp
from .deploy_common import (
    CMD_QOS,
    CONTROLLER_OUTPUTS,
    INPUT_LEAF,
    KEEP_ALL_QOS,
    PLAN_QOS,
    PLAN_STATS_LEAF,
    START_QOS,
    ReadyAnnouncer,
    StepTimer,
    TOPIC_PLAN,
    TOPIC_START,
    declare_pose_filter,
    declare_pose_inputs,
    declare_pose_qos,
    declare_run,
    one_of,
    plan_of,
    POSITIVE,
    subscribe_poses,
    time_ns,
    warn_rejections,
)


class DeployControllerNode(LifecycleNode):
    """See the module docstring. Keyword arguments go to ``rclpy.lifecycle.LifecycleNode``.

    Attributes for inspection (and tests): ``core`` (the ``ControllerCore``; None while
    unconfigured), ``robot``, ``published`` (commands sent), ``active``, ``failure`` (why the
    last configure failed).
    """

    def __init__(self, node_name: str = "deploy_controller", **kwargs):
        super().__init__(node_name, **kwargs)
        self.core = None
        self.robot = None
        self.active = False
        self.failure = ""
        self.published = 0
        self._made = []                             # what configure created, for cleanup
        self._ready = None
        self._ticks = None
        try:
            self._params = CheckedParameters(self)
            declare_executor(self._params)
            autostart = self._params.declare(
                "autostart", False, "Configure and activate at startup (else wait for "
                "'ros2 lifecycle set ... configure' and 'activate')")
            if autostart:
                if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                    raise self._failure_exc     # refused at startup, as an unmanaged node is
                self.trigger_activate()
        except BaseException:
            self.destroy_node()
            raise

    # ----- lifecycle -------------------------------------------------------------------------
    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            self._setup()
        except (ParameterException, ValueError, OSError) as e:   # refused: a bad run_dir, ...
            self.failure = str(e)
            self._failure_exc = e
            self.get_logger().error(f"configure failed: {e}")
            self._release()
            return TransitionCallbackReturn.FAILURE
        self.failure = ""
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self.active = True
        # ready once the monitor (and a replanner followed) hears this robot's inputs
        readers = 1 + int(bool(self._plan_subs))
        self._ready = ReadyAnnouncer(self, self.robot, self._pose_subs + self._plan_subs,
                                     publishers=[(self._input_pub, readers)])
        if self.core.clock.started:                 # the start came while inactive
            self._ticks.start_at(self.core.clock.t0_ns)
        self.get_logger().info(f"active: commanding {self.robot}")
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._stop()
        self.get_logger().info(f"inactive: {self.robot} sent one zero command and stopped")
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self.active:
            self._stop()
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _stop(self) -> None:
        """One zero command (stamped with the current step, or now), then no more."""
        self._ticks.cancel()
        if self._ready is not None:
            self._ready.cancel()
            self._ready = None
        now = self._now()
        k = self.core.clock.step_at(now)
        stamp_ns = self.core.clock.stamp_ns(k) if k is not None else now
        self._publish_twist(0.0, 0.0, 0.0, stamp_ns)
        self.active = False

    def _release(self) -> None:
        if self._ticks is not None:
            self._ticks.cancel()
        for kind, entity in reversed(self._made):
            getattr(self, f"destroy_{kind}")(entity)
        self._made = []
        self.core = None
        self._ticks = None

    # ----- configure -------------------------------------------------------------------------
    def _setup(self) -> None:
        params = self._params
        run = declare_run(params)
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
                                      bounds=POSITIVE),
            max_linear=params.declare("max_linear", 1.0, "Unicycle: speed limit |v| (m/s); "
                                      "every robot: the fastest it moves, for the jump rule "
                                      "of the pose filter", bounds=POSITIVE),
            max_angular=params.declare("max_angular", 4.0, "Unicycle: turn-rate limit "
                                       "|omega| (rad/s)", bounds=POSITIVE),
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
                                 read_only=False, bounds=POSITIVE,
                                 apply=self._set_pose_timeout)

        wait_plan = params.declare(
            "wait_for_replanner", False, f"Follow a replanner: ready only once {TOPIC_PLAN} "
            f"has a publisher and, in lockstep, step 0 not before the pre-start plan is in "
            f"(the plans on {TOPIC_PLAN} are followed in any case)")

        topics = {r: inputs[r][1] for r in robots}
        pose_filter = declare_pose_filter(params, robots, topics, settings.max_linear)
        self.core = ControllerCore(run, self.robot, settings, add_drift=add_drift,
                                   pose_timeout=timeout, topics=topics, sync=sync,
                                   pose_filter=pose_filter, wait_for_plan=wait_plan)
        self._fingerprint = scenario_fingerprint(s)
        self._plan_refusals = 0
        self.dt = s.dt
        msg_type = TwistStamped if self.stamped else Twist
        self._pub = self._make("lifecycle_publisher", self.create_lifecycle_publisher(
            msg_type, CONTROLLER_OUTPUTS["cmd_vel"], CMD_QOS))
        self._input_pub = self._make("lifecycle_publisher", self.create_lifecycle_publisher(
            Vector3Stamped, CONTROLLER_OUTPUTS[INPUT_LEAF], KEEP_ALL_QOS))
        self._stats_pub = self._make("lifecycle_publisher", self.create_lifecycle_publisher(
            String, CONTROLLER_OUTPUTS[PLAN_STATS_LEAF], START_QOS))
        # the plans before the poses: an executor that finds both ready serves the plan first
        plans = self._make("subscription", self.create_subscription(
            Float64MultiArray, TOPIC_PLAN, self._on_plan, PLAN_QOS))
        self._plan_subs = [plans] if wait_plan else []
        self._pose_subs = [self._make("subscription", sub) for sub in subscribe_poses(
            self, inputs, self.core.needed, self._on_pose, pose_qos)]
        self._make("subscription", self.create_subscription(Header, TOPIC_START,
                                                            self._on_start, START_QOS))
        world = settings.cmd_mode == "holonomic" and settings.cmd_frame == "world"
        self._frame = pose_filter.world_frame if world else "base_link"
        self._world = pose_filter.world_frame
        self._ticks = StepTimer(self, self.dt, self._on_tick)
        self.get_logger().info(
            f"{self.robot} of run {run.run_dir} ({s.name}, iteration {run.iteration}): "
            f"{settings.cmd_mode}, add_drift={add_drift}, needs the poses of "
            f"{', '.join(f'{r} ({inputs[r][1]})' for r in self.core.needed)}; commands on "
            f"{self._pub.topic_name}; waiting for activation and {TOPIC_START}")

    def _make(self, kind: str, entity):
        self._made.append((kind, entity))
        return entity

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
        if self.active:
            self._ticks.start_at(t0)

    def _on_tick(self) -> None:
        if self.active:
            self._send(self.core.on_tick(self._now()))

    def _on_plan(self, msg) -> None:
        plan, why = plan_of(msg, self._fingerprint)
        if plan is None or not self.core.on_plan(plan):
            self._plan_refusals += 1
            if self._plan_refusals == 1:
                self.get_logger().warn(f"plan refused: {why or 'stale or of another horizon'}")
            return
        if self.active and self.core.sync:
            self._send(self.core.on_tick(self._now()))     # step 0 may have waited for it

    def _on_pose(self, robot, x, y, yaw, stamp_ns, frame_id) -> None:
        cmd = self.core.on_pose(robot, x, y, yaw, stamp_ns, self._now(), frame_id,
                                decide=self.active)
        warn_rejections(self, self.core.take_rejections())
        self._send(cmd)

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
        if cmd.step < self.core.scenario.T:         # the input first: the plant waits for cmd_vel
            u = Vector3Stamped()
            u.header.stamp = stamp(cmd.stamp_ns)
            u.header.frame_id = self._world
            u.vector.x, u.vector.y = float(cmd.input[0]), float(cmd.input[1])
            self._input_pub.publish(u)
        self._publish_twist(cmd.linear_x, cmd.linear_y, cmd.angular_z, cmd.stamp_ns)
        if cmd.mode == "horizon" and self.core.counts["horizon"] == 1:
            stats = self.core.plan_stats()
            self._stats_pub.publish(String(data=json.dumps(stats)))
            log.info(f"horizon reached at step {cmd.step}: {self.robot} stops; "
                     f"{stats['replans']} plan(s) applied")

    def _publish_twist(self, linear_x, linear_y, angular_z, stamp_ns: int) -> None:
        twist = Twist()
        twist.linear.x = float(linear_x)
        twist.linear.y = float(linear_y)
        twist.angular.z = float(angular_z)
        if self.stamped:
            msg = TwistStamped()
            msg.header.stamp = stamp(stamp_ns)
            msg.header.frame_id = self._frame
            msg.twist = twist
        else:
            msg = twist
        self._pub.publish(msg)
        self.published += 1


def main(args=None) -> int:
    return spin_node("deploy_controller", DeployControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

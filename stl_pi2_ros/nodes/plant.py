"""The simulator's plant mode: one rollout of the run's robots, on standard topics.

Publishes each robot's pose on ``/<robot>/pose`` (``geometry_msgs/PoseStamped``, frame
``world``; also ``nav_msgs/Odometry`` on ``/<robot>/odom`` with ``publish_odom``) and moves the
robots with what comes on ``/<robot>/cmd_vel`` (``TwistStamped``, or ``Twist`` with
``cmd_stamped: false``), as ``deploy.PlantCore`` integrates it: holonomic robots with the
consensus coupling added by the plant (so the controllers send ``u_i`` alone), or unicycles.
Process noise with ``noise: true``. Any other simulator that speaks these topics can take its
place.

Two ways to keep time:

* real time (``lockstep: false``): a timer every ``dt`` of the node's clock; each step uses the
  newest command of each robot (zero once older than ``cmd_timeout``, as a robot's own
  watchdog does). Once every controller and the monitor have said ``/deploy/ready``
  (``deploy.StartGate``; ``auto_start``) it publishes ``/deploy/start`` with
  ``t_0 = now + start_delay``.
* lockstep (``lockstep: true``), as fast as the commands come: the plant owns ``/clock``
  (sim time starts at 1 s, so no stamp is zero; published again until the start, for nodes
  that join late), waits for every controller and the monitor to be ready, then publishes
  ``/clock`` and the poses of step ``t``, waits for every robot's ``cmd_vel`` stamped with
  that step's time and for the monitor's ``/monitor/ack`` of it (``deploy.CommandBarrier``),
  integrates one step and goes on. Every node then runs on sim time (``use_sim_time``) with
  ``sync: true``; noise-free, it reproduces the training rollout of the learned policy, and
  the monitor's verdict is exact.

``latency`` (seconds, a whole number of steps ``d``): the controllers compute the command of
step ``k`` from the state of step ``k - d`` (the start state before ``d``), the definition of
``stl-pi2 evaluate --latency``: the plant publishes what they see, the poses ``d`` steps old
stamped with the current step, on ``/<robot>/pose_delayed`` (remap the controllers' pose
inputs to them, as ``deploy.launch.py latency:=...`` does); ``/<robot>/pose`` stays the true
pose, which the monitor judges.

With a replanner (``wait_for_replanner: true``, ``deploy.launch.py replan:=true``) the plant
also waits for its ``/deploy/ready`` (said once its pre-start plan is out; a lockstep plant
publishes the start poses for it before the start) and, in lockstep, for its
``/deploy/replanner_ack`` of every step; a replanner whose acknowledgement topic loses its
publisher (it died) is waited for no more. ``seed`` seeds what run 0 of ``stl-pi2 evaluate
--seed`` draws: the noise from ``evaluation_rng(seed)``, the start offset from
``evaluation_offset_rng(seed)``.

Each rollout ends at the horizon: the last poses stay published (real time) or are the last
(lockstep).
"""

from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header

from ..core.streams import evaluation_offset_rng, evaluation_rng
from ..deploy.barrier import MONITOR, REPLANNER, CommandBarrier, StartGate
from ..deploy.plant import ROBOT_MODELS, HeldCommands, PlantCore, latency_steps
from ..deploy.timing import StepClock, seconds_to_ns
from ..deploy.unicycle import quaternion_of_yaw
from .common import CLOCK_QOS, CheckedParameters, declare_executor, spin_node, stamp, steady_clock
from .deploy_common import (
    CMD_QOS,
    DELAYED_LEAF,
    FRAME,
    KEEP_ALL_QOS,
    READY_READER_QOS,
    START_QOS,
    TOPIC_ACK,
    TOPIC_READY,
    TOPIC_REPLANNER_ACK,
    TOPIC_START,
    StepTimer,
    declare_run,
    NON_NEGATIVE,
    one_of,
    POSITIVE,
    start_message,
    time_ns,
    whole_steps,
)

#: Sim time of step 0 in lockstep (ns): not zero, which ROS reads as "no stamp".
LOCKSTEP_T0 = 1_000_000_000
#: Period of the wall-clock timer that checks connections and the lockstep wait (s).
TICK = 0.05
#: The velocity noise std used with ``noise: true`` when the scenario has none (m/s,
#: docs/decisions.md §5).
DEFAULT_NOISE_STD = 0.2


class PlantNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``.

    Attributes for inspection (and tests): ``core`` (the ``PlantCore``), ``clock`` (its
    ``StepClock``), ``started``, ``barrier``.
    """

    def __init__(self, node_name: str = "plant", **kwargs):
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
        self.scenario = s
        model = params.declare("robot_model", "holonomic", "holonomic (linear.x/y) or "
                               "unicycle (linear.x, angular.z)", check=one_of(ROBOT_MODELS))
        add_drift = params.declare(
            "add_drift", True, "Holonomic: add the consensus coupling f(x) of the scenario "
            "(true: the controllers send u_i alone); must be false for unicycles")
        noise = params.declare("noise", False, "Process noise: a velocity disturbance w ~ "
                               "N(0, noise_std^2) per step")
        noise_std = params.declare(
            "noise_std", -1.0, f"Noise std (m/s); negative: the scenario's process_noise.std, "
            f"or {DEFAULT_NOISE_STD} if the scenario has none")
        seed = params.declare("seed", 0, "Seed of the noise and of the start offset: the "
                              "draws of run 0 of 'stl-pi2 evaluate --seed'")
        start_offset = params.declare(
            "start_offset", 0.0, "Metres: each robot starts at a point drawn uniformly in the "
            "disc of this radius around its start (as stl-pi2 evaluate --start-offset); 0: "
            "none", bounds=NON_NEGATIVE)
        self.lockstep = params.declare("lockstep", False, "Own /clock and wait for every "
                                       "robot's command of each step (sim time, as fast as "
                                       "the commands come); false: real time")
        yaw = params.declare("initial_yaw", Parameter.Type.DOUBLE_ARRAY,
                             "Headings (rad) at t = 0, one per robot; unset: 0")
        look_ahead = params.declare(
            "look_ahead", 0.0, "Unicycle: the controllers' look_ahead; the axle starts so that "
            "this point is at the scenario's initial position", bounds=NON_NEGATIVE)
        cmd_frame = params.declare("cmd_frame", "body", "Holonomic: frame of linear.x/y",
                                   check=one_of(("body", "world")))
        self.stamped = params.declare("cmd_stamped", True, "Commands are TwistStamped (true) "
                                      "or Twist (false; not in lockstep)")
        cmd_timeout = params.declare("cmd_timeout", 0.5, "Real time: seconds after which a "
                                     "robot's last command is dropped (zero)",
                                     bounds=POSITIVE)
        self.step_timeout = params.declare(
            "step_timeout", 2.0, "Lockstep: wall seconds to wait for the commands of a step "
            "before warning and publishing its poses again", read_only=False,
            bounds=POSITIVE, apply=lambda v: setattr(self, "step_timeout", v))
        self.auto_start = params.declare("auto_start", True, f"Publish {TOPIC_START} once "
                                         f"every controller and the monitor has said "
                                         f"{TOPIC_READY}")
        self.start_delay = params.declare("start_delay", 1.0, "Real time: seconds between "
                                          "the start and t0", bounds=NON_NEGATIVE)
        wait_monitor = params.declare(
            "wait_for_monitor", True, f"Wait for the monitor: its {TOPIC_READY} before the "
            f"start and, in lockstep, its {TOPIC_ACK} of every step (false: controllers only; "
            f"the verdict may then miss samples)")
        latency = params.declare(
            "latency", 0.0, "Seconds (a whole number of steps d) by which the state the "
            "controllers see lags: the command of step k from the state of step k - d, on "
            f"/<robot>/{DELAYED_LEAF}", check=whole_steps(s.dt))
        wait_replanner = params.declare(
            "wait_for_replanner", False, f"Wait for the replanner: its {TOPIC_READY} (its "
            f"pre-start plan is out) before the start and, in lockstep, its "
            f"{TOPIC_REPLANNER_ACK} of every step (a replanner that goes away is waited for no "
            f"more)")
        publish_odom = params.declare("publish_odom", False, "Also publish nav_msgs/Odometry "
                                      "on /<robot>/odom")
        if self.lockstep and not self.stamped:
            raise ValueError("cmd_stamped = false with lockstep = true: the lockstep matches "
                             "commands to steps by their stamps")

        std = 0.0
        if noise:
            std = s.noise_std if noise_std < 0 else np.full(s.R, noise_std)
            if noise_std < 0 and not np.any(s.noise_std > 0):
                std = np.full(s.R, DEFAULT_NOISE_STD)
        self.core = PlantCore(s, robot_model=model, add_drift=add_drift, noise_std=std,
                              rng=evaluation_rng(seed),
                              offset_rng=evaluation_offset_rng(seed), initial_yaw=yaw,
                              look_ahead=look_ahead, cmd_frame=cmd_frame,
                              latency_steps=latency_steps(latency, s.dt),
                              start_offset=start_offset)
        self.clock = StepClock(s.dt, s.T)
        self.gate = StartGate(s.robots + ((MONITOR,) if wait_monitor else ())
                              + ((REPLANNER,) if wait_replanner else ()))
        acks = (((MONITOR,) if wait_monitor else ())
                + ((REPLANNER,) if wait_replanner else ())) if self.lockstep else ()
        self.barrier = CommandBarrier(s.robots, acks=acks)
        self.held = HeldCommands(s.robots, cmd_timeout)
        self.started = False
        self.finished = False
        self._waiting_since = 0.0

        self._pose_pubs = [self.create_publisher(PoseStamped, f"/{r}/pose", CMD_QOS)
                           for r in s.robots]
        self._delayed_pubs = [self.create_publisher(PoseStamped, f"/{r}/{DELAYED_LEAF}",
                                                    CMD_QOS)
                              for r in s.robots] if self.core.latency_steps else []
        self._odom_pubs = [self.create_publisher(Odometry, f"/{r}/odom", CMD_QOS)
                           for r in s.robots] if publish_odom else []
        self._start_pub = self.create_publisher(Header, TOPIC_START, START_QOS)
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS) \
            if self.lockstep else None
        cmd_type = TwistStamped if self.stamped else Twist
        self._cmd_subs = [self.create_subscription(
            cmd_type, f"/{r}/cmd_vel", lambda msg, r=r: self._on_cmd(r, msg), CMD_QOS)
            for r in s.robots]
        self.create_subscription(Header, TOPIC_READY, self._on_ready, READY_READER_QOS)
        self._ack_sub = self.create_subscription(
            Header, TOPIC_ACK, lambda m: self._on_ack(MONITOR, m),
            KEEP_ALL_QOS) if MONITOR in acks else None
        self._replanner_ack_sub = self.create_subscription(
            Header, TOPIC_REPLANNER_ACK, lambda m: self._on_ack(REPLANNER, m),
            KEEP_ALL_QOS) if REPLANNER in acks else None
        self._replanner_gone = False
        self._wall = self.create_timer(TICK, self._on_wall_tick, clock=steady_clock())
        # real time: the initial poses every dt until t0, then steps in phase with t0
        self._idle = None if self.lockstep else self.create_timer(s.dt, self._on_idle_tick)
        self._ticks = StepTimer(self, s.dt, self._on_tick)
        if self.lockstep:
            self._publish_clock(LOCKSTEP_T0)
        self.get_logger().info(
            f"plant of {s.name} ({run.run_dir}): {s.R} {model} robot(s), "
            f"{'lockstep on /clock' if self.lockstep else 'real time'}, noise std "
            f"{np.max(self.core.noise_std):g} m/s, add_drift={add_drift}, start offset "
            f"{start_offset:g} m, latency "
            f"{self.core.latency_steps} step(s); waiting for {', '.join(self.gate.missing)}")

    # ----- connection and start --------------------------------------------------------------
    def _on_ready(self, msg: Header) -> None:
        if self.gate.ready(msg.frame_id):
            self.get_logger().info(f"{msg.frame_id} is ready"
                                   + (f"; waiting for {', '.join(self.gate.missing)}"
                                      if self.gate.missing else ""))

    def _connected(self) -> bool:
        return (self.gate.open
                and all(sub.get_publisher_count() > 0 for sub in self._cmd_subs)
                and (self._ack_sub is None or self._ack_sub.get_publisher_count() > 0))

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _start(self) -> None:
        self.started = True
        t0 = LOCKSTEP_T0 if self.lockstep else self._now() + seconds_to_ns(self.start_delay)
        self.clock.start(t0)
        self._start_pub.publish(start_message(t0))
        self.get_logger().info(f"start at t0 = {t0 / 1e9:.3f} s: {self.scenario.T} steps of "
                               f"{self.scenario.dt} s")
        if self.lockstep:
            self._publish_step()
        else:
            self._ticks.start_at(t0)

    def _on_wall_tick(self) -> None:
        if not self.started:
            if self.auto_start and self._connected():
                self._start()
            elif self.lockstep:
                self._publish_clock(LOCKSTEP_T0)    # for the nodes that join late
                if REPLANNER in self.gate.participants:
                    # the start, for the pre-start plan; unstamped (0: taken at receipt), so
                    # that a node whose sim clock has not started yet (it reads 0) does not
                    # reject it as a pose from the future
                    self._publish_poses(0)
            return
        if self.lockstep and not self.finished:
            self._check_replanner()
        if self.lockstep and not self.finished and \
                time.monotonic() - self._waiting_since > self.step_timeout:
            self.get_logger().warn(
                f"step {self.core.t}: no command from {', '.join(self.barrier.missing)} "
                f"(stamped {self.barrier.stamp_ns / 1e9:.3f} s) within {self.step_timeout} s; "
                f"publishing the poses of the step again")
            self._publish_step()

    # ----- lockstep --------------------------------------------------------------------------
    def _publish_step(self) -> None:
        """/clock and the poses of the current step; wait for its commands."""
        k = self.core.t
        t = self.clock.stamp_ns(k)
        self._publish_clock(t)
        self._publish_poses(t)
        self._waiting_since = time.monotonic()
        if self.core.done:
            if not self.finished:
                self.finished = True
                self.get_logger().info(f"rollout finished at step {k}")
            return
        if self.barrier.stamp_ns != t:
            self.barrier.expect(t)

    def _on_cmd(self, robot: str, msg) -> None:
        twist = msg.twist if self.stamped else msg
        cmd = (twist.linear.x, twist.linear.y, twist.angular.z)
        if not self.lockstep:
            self.held.update(robot, self._now(), cmd)
            return
        if not self.started or self.finished:
            return
        self._offer(robot, time_ns(msg.header.stamp), cmd)

    def _on_ack(self, name: str, msg: Header) -> None:
        if self.started and not self.finished:
            self._offer(name, time_ns(msg.stamp))

    def _check_replanner(self) -> None:
        """A replanner that went away (died, stopped) is waited for no more."""
        sub = self._replanner_ack_sub
        if sub is None or self._replanner_gone or sub.get_publisher_count() > 0:
            return
        self._replanner_gone = True
        self.get_logger().warn("the replanner has gone: going on without it (the controllers "
                               "keep its last plan)")
        if self.barrier.drop(REPLANNER) and self.started and not self.finished:
            self.core.step(self.barrier.ordered())
            self._publish_step()

    def _offer(self, name: str, stamp_ns: int, cmd=None) -> None:
        if self.barrier.offer(name, stamp_ns, cmd) == "complete":
            self.core.step(self.barrier.ordered())
            self._publish_step()

    # ----- real time -------------------------------------------------------------------------
    def _on_idle_tick(self) -> None:
        now = self._now()
        if self.clock.step_at(now) is None:         # before t0: the initial poses
            self._publish_poses(now)
        else:
            self.destroy_timer(self._idle)

    def _on_tick(self) -> None:
        now = self._now()
        k = self.clock.step_at(now)
        if k is None:
            return
        while self.core.t < min(k, self.scenario.T):
            self.core.step(self.held.current(now))
        if self.core.done and not self.finished:
            self.finished = True
            self.get_logger().info(f"rollout finished at step {self.core.t}")
        self._publish_poses(self.clock.stamp_ns(self.core.t) if not self.finished else now)

    # ----- publishing ------------------------------------------------------------------------
    def _publish_clock(self, t_ns: int) -> None:
        self._clock_pub.publish(ClockMsg(clock=stamp(t_ns)))

    def _publish_poses(self, t_ns: int) -> None:
        """The true poses, stamped ``t_ns``, and under latency the ones the controllers see:
        stamped ``t_ns`` in lockstep (the step they are for), else with their own time.
        """
        when = stamp(t_ns)
        if self._delayed_pubs:
            d_ns = 0 if self.lockstep else self.core.latency_steps * self.clock.step_ns
            seen = stamp(max(t_ns - d_ns, 0))
            for i, pub in enumerate(self._delayed_pubs):
                pub.publish(self._pose_msg(seen, *self.core.seen_pose(i)))
        for i, pub in enumerate(self._pose_pubs):
            msg = self._pose_msg(when, *self.core.pose(i))
            pub.publish(msg)
            if self._odom_pubs:
                odom = Odometry()
                odom.header = msg.header
                odom.child_frame_id = f"{self.scenario.robots[i]}/base_link"
                odom.pose.pose = msg.pose
                self._odom_pubs[i].publish(odom)

    @staticmethod
    def _pose_msg(when, x, y, yaw) -> PoseStamped:
        msg = PoseStamped()
        msg.header.stamp = when
        msg.header.frame_id = FRAME
        msg.pose.position.x = x
        msg.pose.position.y = y
        (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
         msg.pose.orientation.w) = quaternion_of_yaw(yaw)
        return msg


def main(args=None) -> int:
    return spin_node("plant", PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

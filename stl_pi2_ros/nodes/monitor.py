"""The monitor: the STL robustness of a deployment, online, from the robots' poses.

Subscribes to every robot's pose (as the controllers: ``<robot>.pose_type``, remappable
topics) and to ``/deploy/start``, samples the task points once per step ``dt`` from the poses'
stamps (when every robot's pose of the step is in, or, without ``sync``, once the node's
clock is ``sample_grace`` past the step's end; see ``deploy.MonitorCore``) and publishes

* ``/monitor/robustness`` (``std_msgs/Float64MultiArray``) at every step: a ``4 x M`` array,
  row-major, ``layout.dim = [("rho_psi,gamma,rho_max,rho_phi_so_far", 4, 4M),
  ("subtask", M, M)]``: ``data[0:M]`` is ``rho^psi`` of every subtask now, ``data[M:2M]`` the
  funnels' lower edges ``gamma(t)``, ``data[2M:3M]`` their upper edges ``rho_max``,
  ``data[3M:4M]`` each subtask's robustness of the trace so far (held at the last sample);
* ``/monitor/verdict`` (``std_msgs/String``, latched) once the horizon's sample is in: JSON with
  ``cost``, ``robustness``, ``subtask_robustness``, ``satisfied``, ``run_dir`` (and
  ``rho_min``, ``scenario``, ``cost_name``, ``steps``, ``held_samples``, ``held_inputs``,
  ``rejected_poses``, ``exact``, ``cost_from``; with ``plan_stats: true``, replanning:
  ``replans``, ``plan_latency_ms``, ``plan_gap_max_ms``, ``replans_per_robot``,
  ``plan_stats_missing``, from the controllers' ``/<robot>/plan_stats``). ``robustness`` is
  ``Task.robustness`` of the sampled trace: what ``stl-pi2 evaluate`` gives for it. The cost
  is that of the inputs the controllers sent on ``/<robot>/policy_input`` (``cost_from:
  commands``), or of the motion (``cost_from: motion``, for controllers that do not send
  them). ``exact`` is true only in
  lockstep with nothing held: in real time the verdict says how far it can be trusted
  (``held_samples``, ``held_inputs``).

In lockstep (``sync``) it acknowledges each step on ``/monitor/ack`` once it has the step's
poses and every input before it, and the plant waits for that: no pose sample is lost however
loaded the machine. It says ``/deploy/ready`` once it hears every robot's poses and inputs.
Every pose passes ``deploy.PoseFilter`` first (docs/faults.md, "Bad poses").

Service ``/monitor/start`` (``std_srvs/Trigger``) publishes ``/deploy/start`` with
``t_0 = now + start_delay``, for robots without the plant (the plant starts its own runs).
The logic is ``deploy.MonitorCore``'s.
"""

from __future__ import annotations

import json
import time

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, String
from std_srvs.srv import Trigger

from .common import CheckedParameters, declare_executor, spin_node, stamp, steady_clock
from .deploy_common import (
    INPUT_LEAF,
    KEEP_ALL_QOS,
    MONITOR_NAMES,
    PLAN_STATS_LEAF,
    SERVICE_START,
    START_QOS,
    ReadyAnnouncer,
    StepTimer,
    TOPIC_START,
    CMD_QOS,
    declare_pose_filter,
    declare_pose_inputs,
    declare_pose_qos,
    declare_run,
    declare_sample_grace,
    NON_NEGATIVE,
    one_of,
    POSITIVE,
    start_message,
    subscribe_poses,
    time_ns,
    warn_rejections,
)
from ..deploy.barrier import MONITOR
from ..deploy.monitor import COST_FROM, MonitorCore

#: ``layout.dim[0].label`` of /monitor/robustness: the four rows.
ROWS = "rho_psi,gamma,rho_max,rho_phi_so_far"


class MonitorNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``.

    Attributes for inspection (and tests): ``core`` (the ``MonitorCore``), ``published``.
    """

    def __init__(self, node_name: str = "monitor", **kwargs):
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
        look_ahead = params.declare(
            "look_ahead", 0.0, "Distance (m) ahead of each pose of the point that the task is "
            "about: the controllers' look_ahead for unicycles, 0.0 for holonomic robots",
            bounds=NON_NEGATIVE)
        sync = params.declare("sync", False, "Lockstep with a plant: sample step k when the "
                              "poses stamped with step k are in")
        self.start_delay = params.declare(
            "start_delay", 1.0, f"Seconds between a call of {SERVICE_START} and t0",
            read_only=False, bounds=NON_NEGATIVE,
            apply=lambda v: setattr(self, "start_delay", v))
        cost_from = params.declare(
            "cost_from", COST_FROM[0], "Inputs of the verdict's cost: commands (what the "
            "controllers sent on /<robot>/policy_input) or motion (inferred from the poses, "
            "for controllers that do not send them)", check=one_of(COST_FROM))
        max_linear = params.declare("max_linear", 1.0, "The fastest a robot moves (m/s), for "
                                    "the jump rule of the pose filter", bounds=POSITIVE)
        plan_stats = params.declare(
            "plan_stats", False, f"Replanning: add replans and plan_latency_ms to the "
            f"verdict, from each controller's /<robot>/{PLAN_STATS_LEAF} at the horizon (the "
            f"verdict waits for them, at most plan_stats_timeout)")
        self.plan_stats_timeout = params.declare(
            "plan_stats_timeout", 2.0, "Wall seconds the verdict waits for the controllers' "
            "plan statistics once everything else is in", bounds=POSITIVE)
        inputs = declare_pose_inputs(params, s.robots)
        pose_qos = declare_pose_qos(params)
        topics = {r: inputs[r][1] for r in s.robots}
        self.core = MonitorCore(s, topics, look_ahead=look_ahead, sync=sync,
                                run_dir=str(run.run_dir), cost_from=cost_from,
                                pose_filter=declare_pose_filter(params, s.robots, topics,
                                                                max_linear),
                                plan_stats=plan_stats,
                                sample_grace=declare_sample_grace(params))
        self.published = 0
        self._sent = None                           # the verdict published last
        M = len(s.subtasks)
        self._dims = [MultiArrayDimension(label=ROWS, size=4, stride=4 * M),
                      MultiArrayDimension(label="subtask", size=M, stride=M)]
        names = MONITOR_NAMES
        self._rob_pub = self.create_publisher(Float64MultiArray, names["robustness"], CMD_QOS)
        self._verdict_pub = self.create_publisher(String, names["verdict"], START_QOS)
        self._start_pub = self.create_publisher(Header, TOPIC_START, START_QOS)
        self._ack_pub = self.create_publisher(Header, names["ack"], KEEP_ALL_QOS) \
            if sync else None
        subs = subscribe_poses(self, inputs, s.robots, self._on_pose, pose_qos)
        if cost_from == "commands":
            subs += [self.create_subscription(
                Vector3Stamped, f"/{r}/{INPUT_LEAF}", lambda m, r=r: self._on_input(r, m),
                KEEP_ALL_QOS) for r in s.robots]
        self.create_subscription(Header, TOPIC_START, self._on_start, START_QOS)
        if plan_stats:
            for r in s.robots:
                self.create_subscription(String, f"/{r}/{PLAN_STATS_LEAF}",
                                         lambda m, r=r: self._on_plan_stats(r, m), START_QOS)
            self._stats_since = None
            self.create_timer(0.1, self._check_plan_stats, clock=steady_clock())
        self._ready = ReadyAnnouncer(self, MONITOR, subs)
        self.create_service(Trigger, names["start"], self._on_start_service)
        self._ticks = StepTimer(self, s.dt, self._on_tick)
        self.get_logger().info(
            f"monitoring {s.name} of {run.run_dir}: {M} subtasks, {s.T} steps of {s.dt} s; "
            f"waiting for {TOPIC_START} (or call {SERVICE_START})")

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_start(self, msg: Header) -> None:
        t0 = time_ns(msg.stamp)
        if self.core.on_start(t0):
            self.get_logger().info(f"start at t0 = {t0 / 1e9:.3f} s")
            self._ticks.start_at(t0)

    def _on_start_service(self, request, response):
        t0 = self._now() + int(round(self.start_delay * 1e9))
        self._start_pub.publish(start_message(t0))
        response.success = True
        response.message = f"published {TOPIC_START} with t0 = {t0 / 1e9:.3f} s"
        return response

    def _on_pose(self, robot, x, y, yaw, stamp_ns, frame_id) -> None:
        core = self.core
        statuses = core.on_pose(robot, x, y, yaw, stamp_ns, self._now(), frame_id)
        warn_rejections(self, core.take_rejections())
        if (self._ack_pub is not None and not statuses and core.last_ack is not None
                and stamp_ns <= core.last_ack):
            # the plant published a step again (it lacked something): say it once more
            self._ack_pub.publish(Header(stamp=stamp(core.last_ack)))
        self._publish(statuses)

    def _on_input(self, robot, msg) -> None:
        self.core.on_input(robot, time_ns(msg.header.stamp), (msg.vector.x, msg.vector.y))
        self._publish([])

    def _on_plan_stats(self, robot, msg) -> None:
        try:
            got = json.loads(msg.data)
            replans, lat = int(got["replans"]), list(got["latencies_ms"])
            adopted = [int(k) for k in got.get("adopted_steps", [])]
        except (ValueError, KeyError, TypeError):
            self.get_logger().warn(f"malformed plan statistics of {robot}: {msg.data[:200]!r}")
            return
        self.core.on_plan_stats(robot, replans, lat, adopted)
        self._publish([])

    def _check_plan_stats(self) -> None:
        if not self.core.waiting_for_plan_stats:
            self._stats_since = None
            return
        now = time.monotonic()
        if self._stats_since is None:
            self._stats_since = now
        elif now - self._stats_since > self.plan_stats_timeout:
            missing = [r for r in self.core.scenario.robots if r not in self.core.plan_stats]
            self.get_logger().warn(f"no plan statistics from {', '.join(missing)} within "
                                   f"{self.plan_stats_timeout} s: the verdict goes without")
            self.core.give_up_plan_stats()
            self._publish([])

    def _on_tick(self) -> None:
        self._publish(self.core.on_tick(self._now()))

    def _publish(self, statuses) -> None:
        for t in self.core.take_acks():             # first: the plant is waiting for it
            self._ack_pub.publish(Header(stamp=stamp(t)))
        for status in statuses:
            self._publish_status(status)
        v = self.core.verdict
        if v is not None and self._sent is not v:
            self._sent = v
            self._verdict_pub.publish(String(data=json.dumps(v)))
            self.get_logger().info(f"verdict: {json.dumps(v)}")

    def _publish_status(self, status) -> None:
        msg = Float64MultiArray()
        msg.layout.dim = self._dims
        msg.data = np.ascontiguousarray(status, dtype=np.float64).ravel().tolist()
        self._rob_pub.publish(msg)
        self.published += 1


def main(args=None) -> int:
    return spin_node("monitor", MonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

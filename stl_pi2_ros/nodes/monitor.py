"""The monitor: the STL robustness of a deployment, online, from the robots' poses.

Subscribes to every robot's pose (as the controllers: ``<robot>.pose_type``, remappable
topics) and to ``/deploy/start``, samples the task points once per step ``dt`` from the poses'
stamps (when every robot's pose of the step is in, or, without ``sync``, once the node's
clock has left the step; see ``deploy.MonitorCore``) and publishes

* ``/monitor/robustness`` (``std_msgs/Float64MultiArray``) at every step: a ``4 x M`` array,
  row-major, ``layout.dim = [("rho_psi,gamma,rho_max,rho_phi_so_far", 4, 4M),
  ("subtask", M, M)]``: ``data[0:M]`` is ``rho^psi`` of every subtask now, ``data[M:2M]`` the
  funnels' lower edges ``gamma(t)``, ``data[2M:3M]`` their upper edges ``rho_max``,
  ``data[3M:4M]`` each subtask's robustness of the trace so far (held at the last sample);
* ``/monitor/verdict`` (``std_msgs/String``, latched) once the horizon's sample is in: JSON with
  ``cost``, ``robustness``, ``subtask_robustness``, ``satisfied``, ``run_dir`` (and
  ``rho_min``, ``scenario``, ``cost_name``, ``steps``, ``held_samples``). ``robustness`` is
  ``Task.robustness`` of the sampled trace: what ``stl-pi2 evaluate`` gives for it.

Service ``/monitor/start`` (``std_srvs/Trigger``) publishes ``/deploy/start`` with
``t_0 = now + start_delay``, for robots without the plant (the plant starts its own runs).
The logic is ``deploy.MonitorCore``'s.
"""

from __future__ import annotations

import json

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, String
from std_srvs.srv import Trigger

from .common import CheckedParameters, declare_executor, spin_node
from .deploy_common import (
    SERVICE_START,
    START_QOS,
    StepTimer,
    TOPIC_ROBUSTNESS,
    TOPIC_START,
    TOPIC_VERDICT,
    CMD_QOS,
    declare_pose_inputs,
    declare_pose_qos,
    declare_run,
    non_negative,
    start_message,
    subscribe_poses,
    time_ns,
)
from ..deploy.monitor import MonitorCore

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
            check=non_negative)
        sync = params.declare("sync", False, "Lockstep with a plant: sample step k when the "
                              "poses stamped with step k are in")
        self.start_delay = params.declare(
            "start_delay", 1.0, f"Seconds between a call of {SERVICE_START} and t0",
            read_only=False, check=non_negative,
            apply=lambda v: setattr(self, "start_delay", v))
        inputs = declare_pose_inputs(params, s.robots)
        pose_qos = declare_pose_qos(params)
        self.core = MonitorCore(s, {r: inputs[r][1] for r in s.robots},
                                look_ahead=look_ahead, sync=sync, run_dir=str(run.run_dir))
        self.published = 0
        self._sent = None                           # the verdict published last
        M = len(s.subtasks)
        self._dims = [MultiArrayDimension(label=ROWS, size=4, stride=4 * M),
                      MultiArrayDimension(label="subtask", size=M, stride=M)]
        self._rob_pub = self.create_publisher(Float64MultiArray, TOPIC_ROBUSTNESS, CMD_QOS)
        self._verdict_pub = self.create_publisher(String, TOPIC_VERDICT, START_QOS)
        self._start_pub = self.create_publisher(Header, TOPIC_START, START_QOS)
        subscribe_poses(self, inputs, s.robots, self._on_pose, pose_qos)
        self.create_subscription(Header, TOPIC_START, self._on_start, START_QOS)
        self.create_service(Trigger, SERVICE_START, self._on_start_service)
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

    def _on_pose(self, robot, x, y, yaw, stamp_ns) -> None:
        self._publish(self.core.on_pose(robot, x, y, yaw, stamp_ns, self._now()))

    def _on_tick(self) -> None:
        self._publish(self.core.on_tick(self._now()))

    def _publish(self, statuses) -> None:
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

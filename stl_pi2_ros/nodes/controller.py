"""The controller node of one robot: base law plus learned feedforward, for a whole batch.

It holds the feedforward ``k_t`` of its robot for every rollout of the current batch (from
``/<robot>/feedforward``, latched) and answers each state ``x_t`` on ``/sim/state`` with its
saturated command

.. math:: u_{r,t} = \\mathrm{sat}(\\hat u_r(x_t, t) + k_{r,t})

for all ``B`` rollouts at once (``Model.commands``) on ``/<robot>/command``. The display
rollout's command (the last row, the mean policy) also goes out as ``/<robot>/cmd_vel``,
stamped with the state's sim time. Which states are answered, buffered or dropped is decided
by ``protocol.ControllerState``.
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from ..control_laws import LAW_CODES
from ..protocol import (
    FRAME,
    LABELS_COMMAND,
    TOPIC_STATE,
    ControllerState,
    Header,
    pack,
    robot_topic,
)
from .common import (
    EVENTS_QOS,
    LATCHED_QOS,
    LOCKSTEP_QOS,
    CheckedParameters,
    at_least,
    declare_scenario,
    decode,
    quiet_publisher,
    quiet_subscription,
    sim_ns,
    spin_node,
    stamp,
    to_msg,
)

_LAWS = {code: name for name, code in LAW_CODES.items()}


class ControllerNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``.

    Attributes for inspection (and tests): ``robot``, ``index``, ``state``
    (the ``ControllerState``, with its drop ``counts``), ``answered`` (commands sent).
    """

    def __init__(self, node_name: str = "controller", **kwargs):
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            self.destroy_node()
            raise

    def _setup(self) -> None:
        params = CheckedParameters(self)
        _, self.scenario = declare_scenario(params)
        robots = list(self.scenario.robots)
        from_ns = self.get_namespace().strip("/")

        def check_robot(value):
            name = value or from_ns
            if name in robots:
                return None
            if not value:
                return (f"no robot given and the namespace {self.get_namespace()!r} is not one "
                        f"of the scenario's robots {robots}")
            return f"not one of the robots {robots} of scenario {self.scenario.name}"

        self.robot = params.declare(
            "robot", "", "Name of the robot this controller drives (one of the scenario's "
            "robots); empty: the node's namespace", check=check_robot) or from_ns
        self.display_every = params.declare(
            "display_every", 10, "Publish /<robot>/cmd_vel of the display rollout every this "
            "many steps (0: never)", read_only=False, check=at_least(0),
            apply=lambda v: setattr(self, "display_every", v))

        s = self.scenario
        self.index = s.robot_index(self.robot)
        self.model = s.model
        self.T, self.n = s.T, s.n
        self.state = ControllerState(self.T)
        self.answered = 0
        r = self.index
        self._robots = (r, r + 1)
        x0 = np.ascontiguousarray(self.model.x0[None])     # load (or compile) the kernel now,
        self.model.commands(x0, 0, np.zeros_like(x0), s.base_law.code, s.base_law.gain,
                            robots=self._robots)          # not within the first step's timeout
        pub, sub = quiet_publisher, quiet_subscription
        self._cmd_pub = pub(self, Float64MultiArray, robot_topic(self.robot, "command"),
                            LOCKSTEP_QOS)
        self._vel_pub = pub(self, TwistStamped, robot_topic(self.robot, "cmd_vel"), EVENTS_QOS)
        sub(self, Float64MultiArray, robot_topic(self.robot, "feedforward"),
            self._on_feedforward, LATCHED_QOS)
        sub(self, Float64MultiArray, TOPIC_STATE, self._on_state, LOCKSTEP_QOS)
        self._cmd_msg = Float64MultiArray()
        self._vel = TwistStamped()
        self._vel.header.frame_id = FRAME
        self.get_logger().info(f"{self.robot} (robot {r + 1} of {s.R}) of scenario {s.name}: "
                               f"waiting for {robot_topic(self.robot, 'feedforward')}")

    # ----- callbacks -------------------------------------------------------------------------
    def _on_feedforward(self, msg) -> None:
        got = decode(msg)
        reason = "not a protocol message"
        if got is not None:
            h, kff = got
            B = kff.shape[0] if kff.ndim == 3 else 0
            if kff.shape != (B, self.T, 2) or B < 1:
                reason = f"payload of shape {kff.shape}, expected (B, {self.T}, 2)"
            elif h.aux0 not in _LAWS:
                reason = f"law code {h.aux0!r}, expected one of {sorted(_LAWS)}"
            elif not (math.isfinite(h.aux1) and h.aux1 >= 0):
                reason = f"gain {h.aux1!r}, expected a finite number >= 0"
            else:
                reason = None
        if reason is not None:
            self.state.counts["malformed"] += 1
            self.get_logger().error(f"ignoring a feedforward: {reason}")
            return
        r = self.index
        full = np.zeros((self.T, B, self.n))           # (T, B, n): full[t] is contiguous
        full[:, :, 2 * r:2 * r + 2] = kff.transpose(1, 0, 2)
        pending = self.state.set_feedforward(h, full, B)
        self.get_logger().debug(f"feedforward of run {h.run} batch {h.batch}: {B} rollouts, "
                                f"law {_LAWS[h.aux0]}")
        if pending is not None:
            self._answer(pending.header, pending.x)

    def _on_state(self, msg) -> None:
        got = decode(msg)
        if got is None or got[1].ndim != 2 or got[1].shape[1] != self.n:
            self.state.counts["malformed"] += 1
            return
        h, x = got
        verdict = self.state.offer_state(h, x)
        if verdict == "ready":
            self._answer(h, x)
        elif verdict != "pending":
            self.get_logger().debug(f"dropped a {verdict} state: run {h.run} batch {h.batch} "
                                    f"step {h.step} epoch {h.aux1:g}")

    def _answer(self, h: Header, x: np.ndarray) -> None:
        st = self.state
        u = self.model.commands(x, h.step, st.feedforward[h.step], st.law, st.gain,
                                robots=self._robots)
        dims, flat = pack(h.run, h.batch, h.step, u, LABELS_COMMAND, aux=(self.index, h.aux1))
        self._cmd_pub.publish(to_msg(dims, flat, self._cmd_msg))
        self.answered += 1
        if self.display_every and h.step % self.display_every == 0:
            v = self._vel
            v.header.stamp = stamp(sim_ns(h.aux0))
            v.twist.linear.x = float(u[-1, 0])
            v.twist.linear.y = float(u[-1, 1])
            self._vel_pub.publish(v)


def main(args=None) -> int:
    return spin_node("controller", ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

r"""The controller node of one robot: base law plus feedforward, for a whole batch.

It answers each state ``x_t`` on ``P/simulator/state`` with its robot's saturated command

.. math:: u_{r,t} = \mathrm{sat}(\hat u_r(x_t, t) + k_{r,t})

for all ``B`` rollouts of its shard at once (``Model.commands``) on ``P/<robot>/command``.
The feedforward ``k_{r,t}`` of every rollout comes either

* from the learner (``learning: central``): ``P/<robot>/feedforward``, latched; or
* from the robot itself (``learning: robots``): on ``P/learner/update`` the learner sends
  the weights of the previous batch and what to draw; the node's ``decentral.RobotLearner``
  updates the robot's own exploration block, draws its samples and forms
  ``k = cumsum(theta)``, and the node reports the block (``theta``, ``cov``) on
  ``P/<robot>/block`` for the learner's records.

A controller started in the middle of a run (respawned after a crash) has no block: it says so
with a ``lost_state`` event on ``P/<robot>/status`` (again every ``LOST_EVERY`` s until answered)
and takes part again once the learner gave the block back on ``P/<robot>/restore``
(``RobotLearner.restore``).

``P`` is the shard prefix (empty, or ``/shard_k`` when the node runs in ``/shard_k/<robot>``).
A message computed for another scenario (its fingerprint) is refused with a message naming
both scenario files, also as a ``refused`` event on ``P/<robot>/status``. The display
rollout's command (the last row) also goes out as ``P/<robot>/cmd_vel``, stamped with the
state's sim time. Which states are answered, buffered or dropped is decided by
``lockstep.ControllerState``.
"""

from __future__ import annotations

import json
import math

import numpy as np
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

from ..core.control_laws import LAW_CODES
from ..training.runner import single_threaded_blas
from ..core.decentral import RobotLearner, SyncError
from ..core.options import CovStructure
from ..graph.lockstep import ControllerState, RunSessions
from ..graph.protocol import (
    FRAME,
    LEAF_BLOCK,
    LEAF_CMD_VEL,
    LEAF_COMMAND,
    LEAF_FEEDFORWARD,
    LEAF_RESTORE,
    LEAF_STATUS,
    TOPIC_RUN,
    TOPIC_STATE,
    TOPIC_UPDATE,
    BlockReport,
    BlockRestore,
    Command,
    Feedforward,
    ProtocolError,
    RobotUpdate,
    State,
    block_payload,
    check_update,
    encode,
    fingerprint_refusal,
    relative,
    scenario_fingerprint,
    split_restore,
)
from .common import (
    EVENTS_QOS,
    LATCHED_QOS,
    LOCKSTEP_QOS,
    CheckedParameters,
    Range,
    declare_executor,
    declare_scenario,
    decode,
    quiet_publisher,
    quiet_subscription,
    shard_of,
    sim_ns,
    spin_node,
    stamp,
    steady_clock,
    to_msg,
)

_LAWS = {code: name for name, code in LAW_CODES.items()}

#: Seconds between two ``lost_state`` events of a controller waiting for its block.
LOST_EVERY = 0.5


class ControllerNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``.

    Attributes for inspection (and tests): ``robot``, ``index``, ``prefix``, ``state``
    (the ``ControllerState``, with its drop ``counts``), ``answered`` (commands sent),
    ``learner`` (the ``RobotLearner`` once ``learning: robots`` started), ``refused``.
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
        declare_executor(params)
        robots = list(self.scenario.robots)
        from_ns = self.get_namespace().rstrip("/").split("/")[-1]

        def check_robot(value):
            name = value or from_ns
            if name in robots:
                return None
            if not value:
                return (f"no robot given and the namespace {self.get_namespace()!r} does not "
                        f"end in one of the scenario's robots {robots}")
            return f"not one of the robots {robots} of scenario {self.scenario.name}"

        self.robot = params.declare(
            "robot", "", "Name of the robot this controller drives (one of the scenario's "
            "robots); empty: the last part of the node's namespace", check=check_robot) or from_ns
        self.display_every = params.declare(
            "display_every", 10, "Publish P/<robot>/cmd_vel of the display rollout every this "
            "many steps (0: never)", read_only=False, bounds=Range(0),
            apply=lambda v: setattr(self, "display_every", v))

        s = self.scenario
        self.index = s.robot_index(self.robot)
        self.prefix = shard_of(self.get_namespace(), self.robot)
        self.model = s.model
        self.T, self.n = s.T, s.n
        self.fingerprint = scenario_fingerprint(s)
        self.state = ControllerState(self.T)
        self.answered = 0
        self.refused = 0
        self.learner: RobotLearner | None = None
        self._announced: dict = {}
        self._sessions = RunSessions()
        r = self.index
        self._robots = (r, r + 1)
        x0 = np.ascontiguousarray(self.model.x0[None])     # load (or compile) the kernel now,
        self.model.commands(x0, 0, np.zeros_like(x0), s.base_law.code, s.base_law.gain,
                            robots=self._robots)          # not within the first step's timeout
        pub, sub = quiet_publisher, quiet_subscription
        P, name = self.prefix, self.robot
        # the robot's topics relative to the namespace (P/<robot>, or P with the robot given
        # as a parameter); the shard's inputs (the simulator's states, the learner's update)
        # are in P, above this namespace, so they are named in full
        in_robot_ns = self.get_namespace() != (P or "/")

        def mine(leaf: str) -> str:
            return leaf if in_robot_ns else f"{name}/{leaf}"

        self._cmd_pub = pub(self, Float64MultiArray, mine(LEAF_COMMAND), LOCKSTEP_QOS)
        self._block_pub = pub(self, Float64MultiArray, mine(LEAF_BLOCK), LATCHED_QOS)
        self._status_pub = pub(self, String, mine(LEAF_STATUS), EVENTS_QOS)
        self._vel_pub = pub(self, TwistStamped, mine(LEAF_CMD_VEL), EVENTS_QOS)
        self._vel_watched = False
        self._ff_sub = sub(self, Float64MultiArray, mine(LEAF_FEEDFORWARD), self._on_feedforward,
                           LATCHED_QOS)
        self._update_sub = sub(self, Float64MultiArray, "/" + relative(TOPIC_UPDATE, P),
                               self._on_update, LATCHED_QOS)
        sub(self, Float64MultiArray, "/" + relative(TOPIC_STATE, P), self._on_state,
            LOCKSTEP_QOS)
        sub(self, String, TOPIC_RUN, self._on_run, LATCHED_QOS)
        sub(self, Float64MultiArray, mine(LEAF_RESTORE), self._on_restore, LATCHED_QOS)
        self._lost = None                 # (header, msg) of the update met without a block
        self._lost_timer = self.create_timer(LOST_EVERY, self._say_lost, clock=steady_clock(),
                                             autostart=False)
        self._cmd_msg = Float64MultiArray()
        self._vel = TwistStamped()
        self._vel.header.frame_id = FRAME
        self.get_logger().info(
            f"{name} (robot {r + 1} of {s.R}) of scenario {s.name}"
            f"{' in shard ' + P if P else ''}: waiting for {self._ff_sub.topic_name}"
            f" or {self._update_sub.topic_name}")

    # ----- checks ----------------------------------------------------------------------------
    def _on_run(self, msg) -> None:
        try:
            announcement = json.loads(msg.data)
            self._announced = dict(announcement)
        except (ValueError, TypeError):
            return
        if self._sessions.seen(announcement):        # its learner started again, same run id
            run = announcement["run"]
            self.state.restart_run(run)
            if self.learner is not None and self.learner.key is not None \
                    and self.learner.key[0] == run:
                self.learner = None
            self.get_logger().info(f"run {run} started again: forgetting what I held of it")

    def _refuse(self, h, what: str, reason: str) -> None:
        self.refused += 1
        self.state.counts["malformed"] += 1
        self.get_logger().error(f"refusing {what}: {reason}")
        self._status_pub.publish(String(data=json.dumps(
            {"event": "refused", "robot": self.robot, "run": h.run, "batch": h.batch,
             "reason": f"{self.robot}: {reason}"})))

    def _same_scenario(self, h, what: str) -> bool:
        if h.fingerprint == self.fingerprint:
            return True
        theirs = self._announced.get("scenario_file") \
            if self._announced.get("run") == h.run else None
        self._refuse(h, what, fingerprint_refusal(what, h.fingerprint, self.fingerprint,
                                                  str(self.scenario.source), theirs))
        return False

    def _law_ok(self, h, what: str) -> bool:
        if h.law_code not in _LAWS:
            self._refuse(h, what, f"law code {h.law_code}, expected one of {sorted(_LAWS)}")
        elif not (math.isfinite(h.gain) and h.gain >= 0):
            self._refuse(h, what, f"gain {h.gain!r}, expected a finite number >= 0")
        else:
            return True
        return False

    # ----- feedforward: from the learner, or from the robot's own learner --------------------
    def _on_feedforward(self, msg) -> None:
        h, kff = decode(Feedforward, msg)
        if h is None:
            self.state.counts["malformed"] += 1
            self.get_logger().error(f"ignoring a feedforward: {kff}")
            return
        what = f"the feedforward of run {h.run} batch {h.batch}"
        if not self._same_scenario(h, what):        # first: another scenario has other shapes
            return
        B = kff.shape[0]
        if h.robot != self.index or kff.shape != (B, self.T, 2) or B < 1:
            self.state.counts["malformed"] += 1
            self.get_logger().error(f"ignoring {what}: robot {h.robot} (I am {self.index}), "
                                    f"payload {kff.shape}, expected (B, {self.T}, 2)")
            return
        if self._law_ok(h, what):
            self._hold(h, kff)

    def _on_update(self, msg) -> None:
        h, w = decode(RobotUpdate, msg)
        try:
            if h is None:
                raise ProtocolError(w)
            check_update(h, w)
        except ProtocolError as e:
            self.state.counts["malformed"] += 1
            self.get_logger().error(f"ignoring an update: {e}")
            return
        what = f"the update of run {h.run} batch {h.batch}"
        if not (self._same_scenario(h, what) and self._law_ok(h, what)):
            return
        if self.learner is None:
            config = self.scenario.pi2.with_overrides(cov_structure=CovStructure.PER_ROBOT)
            self.learner = RobotLearner(self.T, self.index, config)
        try:
            # BLAS on one thread, as the one-process runner and the learner do: the weighted
            # mean of the update is a BLAS product, whose threaded kernels may split its sums
            # differently (docs/decisions.md §23)
            with single_threaded_blas():
                fresh = self.learner.prepare(h.run, h.seed, h.batch, h.draws, h.batch_size,
                                             h.updates, w if w.size else None, h.restart)
        except SyncError as e:
            # behind the run (started mid-run, or given an old latched restore): no block to
            # go on from; ask for it (again)
            if h.updates > self.learner.updates:
                self._lost = (h, msg)
                self._say_lost()
                self._lost_timer.reset()
                return
            self._refuse(h, what, str(e))
            return
        if fresh is None:                  # an older batch (late, or replayed): ignored
            self.state.counts["stale"] += 1
            return
        updates, theta, cov = self.learner.report()
        report = BlockReport(run=h.run, batch=h.batch, updates=updates, robot=self.index)
        self._block_pub.publish(to_msg(*encode(report, block_payload(theta, cov))))
        self._hold(h, self.learner.kff[h.first_row:h.first_row + h.size])

    def _say_lost(self) -> None:
        if self._lost is None:
            self._lost_timer.cancel()
            return
        h = self._lost[0]
        self._status_pub.publish(String(data=json.dumps(
            {"event": "lost_state", "robot": self.robot, "run": h.run, "batch": h.batch,
             "updates": h.updates})))

    def _on_restore(self, msg) -> None:
        h, payload = decode(BlockRestore, msg)
        lost = self._lost
        try:
            if h is None:
                raise ProtocolError(payload)
            theta, cov, theta_hat = split_restore(payload, self.T)
        except ProtocolError:
            self.state.counts["malformed"] += 1
            return
        if (lost is None or h.run != lost[0].run or h.robot != self.index
                or h.fingerprint != self.fingerprint or h.seed != lost[0].seed):
            self.state.counts["unexpected"] += 1          # not asked for: ignored
            return
        try:
            self.learner.restore(h.run, h.seed, h.batch, h.updates, h.draws, h.batch_size,
                                 theta, theta_hat, cov, h.alpha)
        except SyncError as e:
            self.state.counts["malformed"] += 1
            self.get_logger().error(f"ignoring a restore: {e}")
            return
        self._lost = None
        self._lost_timer.cancel()
        self.get_logger().warning(f"block restored after {h.updates} update(s) (batch "
                                  f"{h.batch}): {self.robot} takes part again")
        self._on_update(lost[1])

    def _hold(self, h, kff: np.ndarray) -> None:
        """Keep ``kff (B, T, 2)`` as the feedforward of ``(h.run, h.batch)``."""
        B = kff.shape[0]
        r = self.index
        full = np.zeros((self.T, B, self.n))           # (T, B, n): full[t] is contiguous
        full[:, :, 2 * r:2 * r + 2] = kff.transpose(1, 0, 2)
        # the display rollout's cmd_vel only for a batch that someone watches
        self._vel_watched = self._vel_pub.get_subscription_count() > 0
        pending = self.state.set_feedforward(h, full, B)
        self.get_logger().debug(f"feedforward of run {h.run} batch {h.batch}: {B} rollouts, "
                                f"law {_LAWS[h.law_code]}")
        if pending is not None:
            self._answer(pending.header, pending.x)

    # ----- the lockstep ----------------------------------------------------------------------
    def _on_state(self, msg) -> None:
        h, x = decode(State, msg)
        if h is None or x.ndim != 2 or x.shape[1] != self.n:
            self.state.counts["malformed"] += 1
            return
        verdict = self.state.offer_state(h, x)
        if verdict == "ready":
            self._answer(h, x)
        elif verdict != "pending":
            self.get_logger().debug(f"dropped a {verdict} state: run {h.run} batch {h.batch} "
                                    f"step {h.step} epoch {h.epoch}")

    def _answer(self, h: State, x: np.ndarray) -> None:
        st = self.state
        u = self.model.commands(x, h.step, st.feedforward[h.step], st.law, st.gain,
                                robots=self._robots)
        header = Command(run=h.run, batch=h.batch, epoch=h.epoch, step=h.step, robot=self.index)
        self._cmd_pub.publish(to_msg(*encode(header, u), self._cmd_msg))
        self.answered += 1
        if self._vel_watched and self.display_every and h.step % self.display_every == 0:
            v = self._vel
            v.header.stamp = stamp(sim_ns(h.sim_time))
            v.twist.linear.x = float(u[-1, 0])
            v.twist.linear.y = float(u[-1, 1])
            self._vel_pub.publish(v)


def main(args=None) -> int:
    return spin_node("controller", ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

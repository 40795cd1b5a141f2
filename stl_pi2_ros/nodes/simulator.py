"""The simulator node: integrates all rollouts of a batch in lockstep with the controllers.

For a batch it publishes ``x_t`` of every rollout on ``/sim/state``, waits until every
robot's controller has answered with its command on ``/<robot>/command`` (a
``protocol.StepBarrier``), integrates one step with ``Model.integrate`` and publishes
``x_{t+1}`` straight from the callback that completed step ``t``. After step ``T`` it
publishes the whole batch on ``/sim/trajectory``. Applied in this order the kernels give the
same bits as ``Model.rollout``, so a training through the graph equals ``stl-pi2 train``.

It owns sim time: ``/clock`` advances by ``dt`` per step, over all batches, never backwards;
its own timeouts run on wall time. It also publishes the display rollout (the batch's last
row: the noise-free mean policy) as ``/<robot>/pose`` and ``/<robot>/path``, with the
display rules of the recorded episodes (``recording.display``: heading, decimated path,
stream QoS).

Services: ``/simulator/run_batch`` (``std_srvs/Trigger``) starts the batch whose spec came
last on ``/learner/batch``; ``/simulator/reset`` aborts a running batch.
"""

from __future__ import annotations

import json
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from ..protocol import (
    FRAME,
    LABELS_STATE,
    LABELS_TRAJECTORY,
    SERVICE_RESET,
    SERVICE_RUN_BATCH,
    TOPIC_BATCH,
    TOPIC_CLOCK,
    TOPIC_STATE,
    TOPIC_STATUS,
    TOPIC_TRAJECTORY,
    BatchSpec,
    ProtocolError,
    StepBarrier,
    Watchdog,
    pack,
    read_spec,
    robot_topic,
    scenario_fingerprint,
)
from ..recording.display import DisplayTrack, due
from ..runner import Batch, batch_noise
from .common import (
    CLOCK_QOS,
    EVENTS_QOS,
    LATCHED_QOS,
    LOCKSTEP_QOS,
    TRAJECTORY_QOS,
    CheckedParameters,
    at_least,
    declare_scenario,
    decode,
    positive,
    quiet_publisher,
    quiet_subscription,
    sim_ns,
    spin_node,
    stamp,
    steady_clock,
    to_msg,
)

#: Period of the wall-clock timer that checks the step watchdog (seconds).
TICK = 0.05


class SimulatorNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``.

    Attributes for inspection (and tests): ``running``, ``dropped`` (counts of dropped
    commands by reason), ``last_event`` (the last status event, a dict), ``epoch``.
    """

    def __init__(self, node_name: str = "simulator", **kwargs):
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            self.destroy_node()
            raise

    # ----- construction ----------------------------------------------------------------------
    def _setup(self) -> None:
        params = CheckedParameters(self)
        _, self.scenario = declare_scenario(params)
        self.watchdog = Watchdog(5.0)
        params.declare("step_timeout", 5.0,
                       "Wall seconds to wait for every robot's command of a step before the "
                       "batch is aborted", read_only=False, check=positive,
                       apply=lambda v: setattr(self.watchdog, "timeout", v))
        self.clock_every = params.declare(
            "clock_every", 10, "Publish /clock every this many steps (and at batch start/end)",
            read_only=False, check=at_least(1), apply=lambda v: setattr(self, "clock_every", v))
        self.display_every = params.declare(
            "display_every", 10, "Publish /<robot>/pose of the display rollout every this many "
            "steps (0: only at the end)", read_only=False,
            check=at_least(0), apply=lambda v: setattr(self, "display_every", v))
        self.path_every = params.declare(
            "path_every", 100, "Publish /<robot>/path (every step so far, decimated to at most "
            "251 poses) every this many steps (0: only at the end)", read_only=False, check=at_least(0),
            apply=lambda v: setattr(self, "path_every", v))

        s = self.scenario
        self.model = s.model
        self.robots = s.robots
        self.R, self.T, self.n, self.dt = s.R, s.T, s.n, s.dt
        self.fingerprint = scenario_fingerprint(s)
        x0 = np.ascontiguousarray(self.model.x0[None])     # load (or compile) the kernel now
        self.model.integrate(x0, np.zeros_like(x0), np.zeros_like(x0))
        self.barrier = StepBarrier(self.robots)
        self.dropped = self.barrier.counts
        self.spec_drops = 0
        self.running = False
        self.epoch = 0
        self.last_event: dict | None = None
        self._spec: BatchSpec | None = None
        self._consumed: tuple | None = None
        self._global_step = 0
        self._waiting = False
        self._attempt = 0

        pub, sub = quiet_publisher, quiet_subscription
        self._clock_pub = pub(self, ClockMsg, TOPIC_CLOCK, CLOCK_QOS)
        self._state_pub = pub(self, Float64MultiArray, TOPIC_STATE, LOCKSTEP_QOS)
        self._traj_pub = pub(self, Float64MultiArray, TOPIC_TRAJECTORY, TRAJECTORY_QOS)
        self._status_pub = pub(self, String, TOPIC_STATUS, EVENTS_QOS)
        self._pose_pubs = [pub(self, PoseStamped, robot_topic(r, "pose"), EVENTS_QOS)
                           for r in self.robots]
        self._path_pubs = [pub(self, Path, robot_topic(r, "path"), EVENTS_QOS)
                           for r in self.robots]
        self._track = DisplayTrack(self.R)
        self._pose_msgs: list[dict] = [{} for _ in self.robots]   # index in _track -> msg
        sub(self, Float64MultiArray, TOPIC_BATCH, self._on_spec, LATCHED_QOS)
        self._cmd_subs = [sub(self, Float64MultiArray, robot_topic(name, "command"),
                              lambda msg, r=r: self._on_command(r, msg), LOCKSTEP_QOS)
                          for r, name in enumerate(self.robots)]
        self.create_service(Trigger, SERVICE_RUN_BATCH, self._on_run_batch)
        self.create_service(Trigger, SERVICE_RESET, self._on_reset)
        self._timer = self.create_timer(TICK, self._on_tick, clock=steady_clock(),
                                        autostart=False)
        self._state_msg = Float64MultiArray()
        self.get_logger().info(
            f"scenario {s.name}: robots {list(self.robots)}, T={self.T} steps of "
            f"{self.dt} s; waiting for batches on {TOPIC_BATCH} and {SERVICE_RUN_BATCH}")

    # ----- events ----------------------------------------------------------------------------
    def _event(self, event: str, **fields) -> dict:
        d = {"event": event}
        if self.barrier.run is not None:
            d.update(run=self.barrier.run, batch=self.barrier.batch, attempt=self._attempt,
                     epoch=self.epoch)
        d.update(fields)
        self.last_event = d
        self._status_pub.publish(String(data=json.dumps(d)))
        return d

    # ----- batch specs and services ----------------------------------------------------------
    def _on_spec(self, msg) -> None:
        got = decode(msg)
        try:
            if got is None:
                raise ProtocolError("not a protocol message")
            spec = read_spec(*got)
        except ProtocolError as e:
            self.spec_drops += 1
            self.get_logger().error(f"ignoring a malformed batch spec on {TOPIC_BATCH}: {e}")
            return
        if spec.fingerprint != self.fingerprint:
            self.spec_drops += 1
            reason = (f"batch spec of run {spec.run} batch {spec.batch} is for another scenario "
                      f"(fingerprint {spec.fingerprint}, mine {self.fingerprint} for "
                      f"{self.scenario.name}); start every node with the same scenario file")
            self.get_logger().error(reason)
            self._status_pub.publish(String(data=json.dumps(
                {"event": "refused", "run": spec.run, "batch": spec.batch,
                 "attempt": spec.attempt, "reason": reason})))
            return
        self._spec = spec

    def _on_run_batch(self, request, response):
        spec = self._spec
        if self.running:
            response.success = False
            response.message = (f"busy with run {self.barrier.run} batch {self.barrier.batch} "
                                f"(step {self.barrier.step}/{self.T}); call {SERVICE_RESET} "
                                f"first")
        elif spec is None:
            response.success = False
            response.message = f"no batch spec received on {TOPIC_BATCH}"
        elif spec.key == self._consumed:
            response.success = False
            response.message = (f"no new batch spec since run {spec.run} batch {spec.batch} "
                                f"try {spec.attempt + 1}")
        else:
            self._start(spec)
            response.success = True
            response.message = (f"started run {spec.run} batch {spec.batch} try "
                                f"{spec.attempt + 1}: {spec.size} rollouts of {self.T} steps")
        return response

    def _on_reset(self, request, response):
        if self.running:
            self._event("reset", step=self.barrier.step)
            self._abort()
            response.message = (f"aborted run {self.barrier.run} batch {self.barrier.batch} at "
                                f"step {self.barrier.step}")
        else:
            response.message = "idle"
        response.success = True
        return response

    # ----- a batch ---------------------------------------------------------------------------
    def _start(self, spec: BatchSpec) -> None:
        self._consumed = spec.key
        self.epoch += 1
        self._attempt = spec.attempt
        B = spec.size
        like = Batch(index=spec.batch, theta=np.empty((B, 0, 0)), kff=np.empty((B, 0, 0)),
                     n_samples=spec.n_samples, lam=0.0)
        self._noise = batch_noise(self.scenario, spec.seed, like)
        self._traj = np.empty((B, 2 * self.T + 1, self.n))
        self._x = np.ascontiguousarray(np.broadcast_to(self.model.x0, (B, self.n)))
        self._traj[:, 0] = self._x
        if self._global_step > 0:
            self._global_step += 1          # one idle step between batches: stamps stay unique
        self._track.reset()
        self._pose_msgs = [{} for _ in self.robots]
        self.barrier.start(spec.run, spec.batch, self.epoch, B)
        self.running = True
        self._t_start = time.perf_counter()
        self.watchdog.arm()
        self._timer.reset()
        self._event("batch_started", B=B, n_samples=spec.n_samples, T=self.T)
        self._publish_clock()
        self._waiting = not self._connected()
        if self._waiting:
            self.get_logger().info(f"batch {spec.batch}: waiting for the controllers of "
                                   f"{self._unconnected() or 'some robot'} to connect")
        else:
            self._publish_state()

    def _unconnected(self) -> list[str]:
        """Robots without a matched publisher on ``/<robot>/command``."""
        return [name for name, sub in zip(self.robots, self._cmd_subs)
                if sub.get_publisher_count() == 0]

    def _connected(self) -> bool:
        """Whether every controller is matched on both lockstep topics (best effort)."""
        return (not self._unconnected()
                and self._state_pub.get_subscription_count() >= self.R)

    def _on_tick(self) -> None:
        if not self.running:
            self._timer.cancel()
            return
        if self._waiting and self._connected():
            self._waiting = False
            self._publish_state()
        if self.watchdog.expired():
            self._timeout()

    def _timeout(self) -> None:
        b = self.barrier
        if self._waiting:
            missing = self._unconnected() or list(b.missing)
            why = (f"no controller connected for {', '.join(missing)} "
                   f"({self._state_pub.get_subscription_count()} of {self.R} subscribed to "
                   f"{TOPIC_STATE})")
        else:
            missing = list(b.missing)
            why = f"no command from {', '.join(missing)}"
        self.get_logger().error(
            f"step timeout: {why} for run {b.run} batch {b.batch} step {b.step} within "
            f"{self.watchdog.timeout} s; aborting the batch")
        self._event("timeout", step=b.step, missing=missing, connected=not self._waiting,
                    timeout_s=self.watchdog.timeout, reason=why)
        self._abort()

    def _abort(self) -> None:
        self.barrier.stop()
        self.watchdog.disarm()
        self.running = False
        self._waiting = False
        self._timer.cancel()

    def _on_command(self, r: int, msg) -> None:
        got = decode(msg)
        if got is None:
            self.barrier.counts["malformed"] += 1
            self.get_logger().debug(f"dropped a malformed command of {self.robots[r]}")
            return
        header, u_r = got
        verdict = self.barrier.offer(r, header, u_r)
        if verdict == "complete":
            self._step()
        elif verdict != "accepted":
            self.get_logger().debug(
                f"dropped a {verdict} command of {self.robots[r]}: run {header.run} batch "
                f"{header.batch} step {header.step} epoch {header.aux1:g}")

    def _step(self) -> None:
        b = self.barrier
        t = b.step
        noise = None if self._noise is None else self._noise[:, t]
        u = b.u
        x_t = self._x
        x = self.model.integrate(x_t, u, noise)
        self._x = x
        self._global_step += 1
        t1 = t + 1
        traj = self._traj
        traj[:, t1] = x
        traj[:, self.T + 1 + t] = u
        if t1 < self.T:
            b.advance()
            self.watchdog.kick()
            self._publish_state()          # first: the controllers work while we display
        self._display(t, x_t[-1], u[-1], self._global_step - 1)
        if self.clock_every and t1 % self.clock_every == 0:
            self._publish_clock()
        if t1 == self.T:
            self._display(t1, x[-1], None, self._global_step)
            self._finish()

    def _finish(self) -> None:
        b = self.barrier
        run, batch, attempt = b.run, b.batch, self._attempt
        B = self._traj.shape[0]
        self._abort()
        self._publish_clock()
        wall = time.perf_counter() - self._t_start
        dims, flat = pack(run, batch, self.T, self._traj, LABELS_TRAJECTORY,
                          aux=(B, attempt))
        self._traj_pub.publish(to_msg(dims, flat))
        self._event("batch_finished", B=B, T=self.T, wall_s=wall,
                    step_ms=1e3 * wall / self.T, dropped=dict(self.dropped))

    # ----- publishing ------------------------------------------------------------------------
    def _sim_ns(self) -> int:
        return sim_ns(self._global_step * self.dt)

    def _publish_state(self) -> None:
        b = self.barrier
        dims, flat = pack(b.run, b.batch, b.step, self._x, LABELS_STATE,
                          aux=(self._global_step * self.dt, b.epoch))
        self._state_pub.publish(to_msg(dims, flat, self._state_msg))

    def _publish_clock(self) -> None:
        self._clock_pub.publish(ClockMsg(clock=stamp(self._sim_ns())))

    def _display(self, t: int, x: np.ndarray, u: np.ndarray | None, step: int) -> None:
        """Pose (and path) of the display rollout at step ``t``, as in a recorded episode.

        ``x`` is its state ``x_t (n,)``, stamped with the sim time of global step ``step``;
        ``u`` its command ``u_t (n,)`` (None at ``t = T``). Every step goes into the
        ``DisplayTrack`` (the heading follows every command); poses are published every
        ``display_every`` steps, paths every ``path_every`` steps, both at ``t = T``.
        """
        end = t == self.T
        poses = self._track.add(sim_ns(step * self.dt), x, u)
        if due(t, self.display_every, end):
            for r, pub in enumerate(self._pose_pubs):
                pub.publish(self._pose_msg(r, len(self._track.poses[r]) - 1, poses[r]))
        if due(t, self.path_every, end):
            now = stamp(sim_ns(step * self.dt))
            for r, pub in enumerate(self._path_pubs):
                path = Path()
                path.header.stamp = now
                path.header.frame_id = FRAME
                path.poses = [self._pose_msg(r, j, self._track.poses[r][j])
                              for j in self._track.path_indices(r)]
                pub.publish(path)

    def _pose_msg(self, r: int, j: int, p) -> PoseStamped:
        """The ``PoseStamped`` of robot ``r``'s ``j``-th display pose (built once)."""
        msg = self._pose_msgs[r].get(j)
        if msg is None:
            msg = PoseStamped()
            msg.header.stamp = stamp(p.t_ns)
            msg.header.frame_id = FRAME
            msg.pose.position.x = p.x
            msg.pose.position.y = p.y
            _, _, msg.pose.orientation.z, msg.pose.orientation.w = p.quaternion
            self._pose_msgs[r][j] = msg
        return msg


def main(args=None) -> int:
    return spin_node("simulator", SimulatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

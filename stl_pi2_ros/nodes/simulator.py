"""The simulator node: integrates its rollouts of a batch in lockstep with the controllers.

For a batch it publishes ``x_t`` of every rollout on ``P/simulator/state``, waits until every
robot's controller has answered with its command on ``P/<robot>/command`` (a
``lockstep.StepBarrier``), integrates one step with ``Model.integrate`` and publishes
``x_{t+1}`` straight from the callback that completed step ``t``. After step ``T`` it
publishes the whole batch on ``P/simulator/trajectory``. Applied in this order the kernels give the
same bits as ``Model.rollout``, so a training through the graph equals ``stl-pi2 train``.

``P`` is the node's namespace (empty, or ``/shard_k`` for one of several shards): a shard
simulates the rows ``first_row..first_row+size-1`` of the batch that its ``BatchSpec`` names,
each row with its own noise stream (``runner.rows_draws``; under ``train_under: deployment``
also its own start, and the controllers get each state ``d`` steps late).

It owns sim time: ``/clock`` (``publish_clock``; one shard publishes it) advances by ``dt``
per step, over all batches, never backwards; its own timeouts run on wall time. It also
publishes the display rollout (its last row: with one shard, or on the last shard, the
noise-free mean policy) as ``P/<robot>/pose`` and ``P/<robot>/path``, with the display rules
of the recorded episodes (``recording.display``: heading, decimated path, stream QoS). A batch spec
of another scenario is refused with a message naming both scenario files.

Services: ``P/simulator/run_batch`` (``std_srvs/Trigger``) starts the batch whose spec came
last on ``P/learner/batch``; ``P/simulator/reset`` aborts a running batch.

Names: its own topics and services are node-relative (``~/state``, ``~/run_batch``, ...), the
learner's batch and the robots' topics relative to its namespace (``learner/batch``,
``<robot>/command``), so that the node in ``/shard_k`` needs no prefix of its own; ``/clock``
and ``/learner/run`` are the graph's.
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

from ..graph.lockstep import StepBarrier, Watchdog
from ..graph.protocol import (
    FRAME,
    LEAF_COMMAND,
    LEAF_PATH,
    LEAF_POSE,
    TOPIC_BATCH,
    TOPIC_CLOCK,
    TOPIC_RUN,
    BatchSpec,
    Command,
    ProtocolError,
    State,
    Trajectory,
    check_spec,
    encode,
    fingerprint_refusal,
    relative,
    scenario_fingerprint,
)
from ..recording.display import DisplayTrack, due
from ..training.runner import rows_draws
from .common import (
    CLOCK_QOS,
    EVENTS_QOS,
    LATCHED_QOS,
    LOCKSTEP_QOS,
    TRAJECTORY_QOS,
    SECONDS,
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
        declare_executor(params)
        self.publish_clock = params.declare(
            "publish_clock", True, "Publish /clock (sim time); with several shards one of them "
            "does")
        self.watchdog = Watchdog(5.0)
        params.declare("step_timeout", 5.0,
                       "Wall seconds to wait for every robot's command of a step before the "
                       "batch is aborted", read_only=False, bounds=SECONDS,
                       apply=lambda v: setattr(self.watchdog, "timeout", v))
        self.clock_every = params.declare(
            "clock_every", 10, "Publish /clock every this many steps (and at batch start/end)",
            read_only=False, bounds=Range(1), apply=lambda v: setattr(self, "clock_every", v))
        self.display_every = params.declare(
            "display_every", 10, "Publish /<robot>/pose of the display rollout every this many "
            "steps, and add it to the path (0: only at the end)", read_only=False,
            bounds=Range(0), apply=lambda v: setattr(self, "display_every", v))
        self.path_every = params.declare(
            "path_every", 100, "Publish /<robot>/path (every step so far, decimated to at most "
            "251 poses) every this many steps (0: only at the end)", read_only=False,
            bounds=Range(0),
            apply=lambda v: setattr(self, "path_every", v))

        s = self.scenario
        self.model = s.model
        self.robots = s.robots
        self.R, self.T, self.n, self.dt = s.R, s.T, s.n, s.dt
        self.fingerprint = scenario_fingerprint(s)
        self.prefix = shard_of(self.get_namespace())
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
        self._first_row = 0
        self._delay = 0
        self._announced: dict = {}

        pub, sub = quiet_publisher, quiet_subscription
        self._clock_pub = pub(self, ClockMsg, TOPIC_CLOCK, CLOCK_QOS) \
            if self.publish_clock else None
        self._state_pub = pub(self, Float64MultiArray, "~/state", LOCKSTEP_QOS)
        self._traj_pub = pub(self, Float64MultiArray, "~/trajectory", TRAJECTORY_QOS)
        self._status_pub = pub(self, String, "~/status", EVENTS_QOS)
        self._pose_pubs = [pub(self, PoseStamped, f"{r}/{LEAF_POSE}", EVENTS_QOS)
                           for r in self.robots]
        self._path_pubs = [pub(self, Path, f"{r}/{LEAF_PATH}", EVENTS_QOS) for r in self.robots]
        self._track = DisplayTrack(self.R)
        self._watched = False                         # someone subscribes to poses or paths
        self._pose_msgs: list[dict] = [{} for _ in self.robots]   # index in _track -> msg
        self._spec_sub = sub(self, Float64MultiArray, relative(TOPIC_BATCH), self._on_spec,
                             LATCHED_QOS)
        sub(self, String, TOPIC_RUN, self._on_run, LATCHED_QOS)
        self._cmd_subs = [sub(self, Float64MultiArray, f"{name}/{LEAF_COMMAND}",
                              lambda msg, r=r: self._on_command(r, msg), LOCKSTEP_QOS)
                          for r, name in enumerate(self.robots)]
        self._run_srv = self.create_service(Trigger, "~/run_batch", self._on_run_batch)
        self._reset_srv = self.create_service(Trigger, "~/reset", self._on_reset)
        self._timer = self.create_timer(TICK, self._on_tick, clock=steady_clock(),
                                        autostart=False)
        self._state_msg = Float64MultiArray()
        self.get_logger().info(
            f"scenario {s.name}: robots {list(self.robots)}, T={self.T} steps of "
            f"{self.dt} s; waiting for batches on {self._spec_sub.topic_name} and "
            f"{self._run_srv.service_name}")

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
    def _on_run(self, msg) -> None:
        try:
            self._announced = dict(json.loads(msg.data))
        except (ValueError, TypeError):
            pass

    def _on_spec(self, msg) -> None:
        spec, why = decode(BatchSpec, msg)
        try:
            if spec is None:
                raise ProtocolError(why)
            check_spec(spec)
        except ProtocolError as e:
            self.spec_drops += 1
            self.get_logger().error(f"ignoring a malformed batch spec on "
                                    f"{self._spec_sub.topic_name}: {e}")
            return
        if spec.fingerprint != self.fingerprint:
            self.spec_drops += 1
            theirs = self._announced.get("scenario_file") \
                if self._announced.get("run") == spec.run else None
            reason = fingerprint_refusal(f"the batch spec of run {spec.run} batch {spec.batch}",
                                         spec.fingerprint, self.fingerprint,
                                         str(self.scenario.source), theirs)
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
                                f"(step {self.barrier.step}/{self.T}); call "
                                f"{self._reset_srv.service_name} first")
        elif spec is None:
            response.success = False
            response.message = f"no batch spec received on {self._spec_sub.topic_name}"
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
        self._first_row = spec.first_row
        B = spec.size
        # the rows' starts and noise (train_under: deployment draws them, and the controllers
        # then see each state `delay` steps late): the draws of the one-process runner
        conditions = self.scenario.deployment if spec.deployment else None
        self._delay = 0 if conditions is None else conditions.latency_steps(self.dt)
        x0, self._noise = rows_draws(self.scenario, conditions, spec.seed, spec.batch,
                                     spec.n_samples, spec.first_row, spec.first_row + B)
        self._traj = np.empty((B, 2 * self.T + 1, self.n))
        self._x = np.ascontiguousarray(np.broadcast_to(self.model.x0, (B, self.n))
                                       if x0 is None else x0)
        self._traj[:, 0] = self._x
        if self._global_step > 0:
            self._global_step += 1          # one idle step between batches: stamps stay unique
        self._track.reset()
        self._pose_msgs = [{} for _ in self.robots]
        # poses and paths are built only for a batch that someone watches (RViz, Foxglove, a
        # bag): building them costs the lockstep ~10 % of the simulator's time per step
        self._watched = any(pub.get_subscription_count() > 0
                            for pub in self._pose_pubs + self._path_pubs)
        self.barrier.start(spec.run, spec.batch, self.epoch, B)
        self.running = True
        self._t_start = time.perf_counter()
        self.watchdog.arm()
        self._timer.reset()
        self._event("batch_started", B=B, first_row=spec.first_row, n_samples=spec.n_samples,
                    T=self.T)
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
                   f"{self._state_pub.topic_name})")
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
        header, u_r = decode(Command, msg)
        if header is None:
            self.barrier.counts["malformed"] += 1
            self.get_logger().debug(f"dropped a malformed command of {self.robots[r]}: {u_r}")
            return
        verdict = self.barrier.offer(r, header, u_r)
        if verdict == "complete":
            self._step()
        elif verdict != "accepted":
            self.get_logger().debug(
                f"dropped a {verdict} command of {self.robots[r]}: run {header.run} batch "
                f"{header.batch} step {header.step} epoch {header.epoch}")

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
        header = Trajectory(run=run, batch=batch, attempt=attempt, first_row=self._first_row,
                            steps=self.T)
        self._traj_pub.publish(to_msg(*encode(header, self._traj)))
        self._event("batch_finished", B=B, T=self.T, wall_s=wall,
                    step_ms=1e3 * wall / self.T, dropped=dict(self.dropped),
                    spec_drops=self.spec_drops)

    # ----- publishing ------------------------------------------------------------------------
    def _sim_ns(self) -> int:
        return sim_ns(self._global_step * self.dt)

    def _publish_state(self) -> None:
        b = self.barrier
        header = State(run=b.run, batch=b.batch, epoch=b.epoch, step=b.step,
                       sim_time=self._global_step * self.dt)
        # under a latency of d steps the controllers get the state of step max(t - d, 0)
        seen = (self._x if not self._delay else
                np.ascontiguousarray(self._traj[:, max(b.step - self._delay, 0)]))
        self._state_pub.publish(to_msg(*encode(header, seen), self._state_msg))

    def _publish_clock(self) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=stamp(self._sim_ns())))

    def _display(self, t: int, x: np.ndarray, u: np.ndarray | None, step: int) -> None:
        """Pose (and path) of the display rollout at step ``t``, as in a recorded episode.

        ``x`` is its state ``x_t (n,)``, stamped with the sim time of global step ``step``;
        ``u`` its command ``u_t (n,)`` (None at ``t = T``). Every step goes into the
        ``DisplayTrack`` (the heading follows every command); poses are published every
        ``display_every`` steps, paths every ``path_every`` steps, both at ``t = T``; nothing
        in a batch that had no subscriber on any pose or path topic when it started.
        """
        if not self._watched:
            return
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
        """Return the ``PoseStamped`` of robot ``r``'s ``j``-th display pose (built once)."""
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

"""The learner node: PI^2 training (``runner.Trainer``) with the rollouts done by the graph.

It runs exactly the loop of ``runner.train``::

    while not trainer.done:
        batch = trainer.ask()
        x, u = <the simulator and the controllers simulate batch>
        trainer.tell(batch, x, u)           # + recorder.on_entry, progress topics

where the middle line is: publish each robot's feedforward slice on ``/<robot>/feedforward``
and the batch spec on ``/learner/batch``, call ``/simulator/run_batch`` (``call_async``), and
wait for ``/sim/trajectory`` with this run, batch and try. A try that times out (the
simulator's step timeout, reported on ``/sim/status``, or ``batch_timeout``) is repeated with
the same ``Batch`` after ``/simulator/reset``, up to ``max_retries`` times; then the run stops
with ``summary.json`` status ``failed``. The run directory is the one ``stl-pi2 train`` writes
(``runlog.RunRecorder``).

The method is the scenario's: ``seed``, ``iterations``, ``samples``, ``base_law`` and
``record_every`` take the scenario's values unless given explicitly (``-p``, a params file,
a launch argument), and ``summary.json`` says which were (``settings``).

Everything is driven by callbacks and one wall-clock timer, never a blocking call, so the
node works in any executor (also together with the other nodes in one process). ``done``,
``status`` (``waiting``, ``training``, ``deploying``, ``finished``, ``failed``,
``interrupted``) and ``error`` tell how it ended; ``finished`` is a future that completes
then. With ``deploy: true`` it keeps running the final mean policy with process noise (one
rollout at a time) after training.
"""

from __future__ import annotations

import json
import random
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from ..control_laws import LAW_CODES
from ..errors import ConfigError
from ..protocol import (
    LABELS_FEEDFORWARD,
    SERVICE_RESET,
    SERVICE_RUN_BATCH,
    TOPIC_BATCH,
    TOPIC_COST,
    TOPIC_LAM,
    TOPIC_PROGRESS,
    TOPIC_ROBUSTNESS,
    TOPIC_STATUS,
    TOPIC_TRAJECTORY,
    BatchBook,
    BatchSpec,
    ProtocolError,
    pack,
    pack_spec,
    robot_topic,
    scenario_fingerprint,
    split_trajectory,
)
from ..runlog import RunRecorder
from ..runner import Batch, Trainer, single_threaded_blas
from .common import (
    EVENTS_QOS,
    LATCHED_QOS,
    TRAJECTORY_QOS,
    CheckedParameters,
    at_least,
    declare_scenario,
    decode,
    positive,
    report_refusal,
    steady_clock,
    to_msg,
)

#: Period of the wall-clock timer that drives the state machine (seconds).
TICK = 0.02
#: Wait before asking the simulator again after it refused to start a batch (seconds).
RECALL_DELAY = 0.05


class LearnerNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``."""

    def __init__(self, node_name: str = "learner", **kwargs):
        super().__init__(node_name, **kwargs)
        self.done = False
        self.status = "starting"
        self.error: str | None = None
        self.finished = Future()
        self.recorder: RunRecorder | None = None
        self._closed = False
        try:
            self._setup()
        except BaseException:
            self.close_run("failed")
            self.destroy_node()
            raise

    # ----- construction ----------------------------------------------------------------------
    def _declare(self) -> dict:
        params = CheckedParameters(self)
        p = {}
        p["scenario"], s = declare_scenario(params)
        self.scenario = s
        p["seed"] = params.declare(
            "seed", 0, "Seed of the parameter samples and the process noise (0 <= seed < 2^53)",
            check=lambda v: None if 0 <= v < 2 ** 53 else "expected 0 <= seed < 2^53")
        p["iterations"] = params.declare(
            "iterations", s.pi2.iterations, "PI^2 iterations K (default: the scenario's)",
            check=at_least(1))
        p["samples"] = params.declare(
            "samples", s.pi2.samples, "Samples N per iteration (default: the scenario's)",
            check=at_least(2))
        p["base_law"] = params.declare(
            "base_law", s.base_law.kind,
            f"Base law, one of {sorted(LAW_CODES)} (default: the scenario's)",
            check=lambda v: None if v in LAW_CODES else f"expected one of {sorted(LAW_CODES)}")
        p["out_dir"] = params.declare(
            "out_dir", "", "Run directory (summary.json, theta.npz, episodes/); empty: "
            "runs/<scenario>-<base_law>-s<seed> in the working directory")
        p["record_every"] = params.declare(
            "record_every", s.record_every, "Record iterations 0, 1, every E-th and the last "
            "(-1: none; default: the scenario's recording.every)", check=at_least(-1))
        p["run_id"] = params.declare(
            "run_id", 0, "Run id in every message (1 .. 2^31-1); 0: a random one",
            check=lambda v: None if 0 <= v < 2 ** 31 else "expected 0 <= run_id < 2^31")
        self.startup_timeout = params.declare(
            "startup_timeout", 30.0, "Wall seconds to wait for the simulator and every "
            "controller before giving up", read_only=False, check=positive,
            apply=lambda v: setattr(self, "startup_timeout", v))
        self.batch_timeout = params.declare(
            "batch_timeout", 120.0, "Wall seconds one try of a batch may take before it is "
            "retried", read_only=False, check=positive,
            apply=lambda v: setattr(self, "batch_timeout", v))
        self.max_retries = params.declare(
            "max_retries", 2, "Tries of a failed batch after the first, before the run stops "
            "as failed", read_only=False, check=at_least(0), apply=self._set_retries)
        p["deploy"] = params.declare(
            "deploy", False, "After training, keep running the final mean policy with process "
            "noise (one rollout at a time) for inspection")
        self.deploy_pause = params.declare(
            "deploy_pause", 1.0, "Wall seconds between two deployment rollouts",
            read_only=False, check=lambda v: None if v >= 0 else "expected a number >= 0",
            apply=lambda v: setattr(self, "deploy_pause", v))
        return p

    def _set_retries(self, value: int) -> None:
        self.max_retries = value
        if hasattr(self, "book"):
            self.book.max_retries = value

    def _explicit(self, names) -> dict:
        """``{name: "parameter"}`` for the parameters given explicitly (``-p``, params file,
        launch argument, ``parameter_overrides``) rather than defaulted to the scenario's."""
        given = getattr(self, "_parameter_overrides", {})    # rclpy keeps them per node
        return {name: "parameter" for name in names if name in given}

    def _setup(self) -> None:
        p = self._declare()
        s = self.scenario
        sources = self._explicit(("seed", "iterations", "samples", "base_law", "record_every"))
        override = {k: p[k] for k in ("iterations", "samples") if k in sources}
        try:
            self.trainer = Trainer(s, base_law=p["base_law"] if "base_law" in sources else None,
                                   seed=p["seed"], **override)
        except ConfigError as e:
            raise ParameterException(str(e), ["iterations", "samples", "base_law"]) from None
        self.run_id = p["run_id"] or random.SystemRandom().randrange(1, 2 ** 31)
        self.book = BatchBook(self.run_id, self.max_retries)
        self.deploy = p["deploy"]
        self.fingerprint = scenario_fingerprint(s)
        self.robots = s.robots
        self.T, self.n = s.T, s.n
        law = self.trainer.law
        self.run_dir = Path(p["out_dir"] or f"runs/{s.name}-{law.kind}-s{self.trainer.seed}")
        self.ignored = 0               # trajectories of another run / batch / try

        self._batch_pub = self.create_publisher(Float64MultiArray, TOPIC_BATCH, LATCHED_QOS)
        self._ff_pubs = [self.create_publisher(Float64MultiArray, robot_topic(r, "feedforward"),
                                               LATCHED_QOS) for r in self.robots]
        self._progress_pub = self.create_publisher(String, TOPIC_PROGRESS, EVENTS_QOS)
        self._cost_pub = self.create_publisher(Float64, TOPIC_COST, EVENTS_QOS)
        self._rho_pub = self.create_publisher(Float64, TOPIC_ROBUSTNESS, EVENTS_QOS)
        self._lam_pub = self.create_publisher(Float64, TOPIC_LAM, EVENTS_QOS)
        self._traj_sub = self.create_subscription(Float64MultiArray, TOPIC_TRAJECTORY,
                                                  self._on_trajectory, TRAJECTORY_QOS)
        self.create_subscription(String, TOPIC_STATUS, self._on_status, EVENTS_QOS)
        self._run_cli = self.create_client(Trigger, SERVICE_RUN_BATCH)
        self._reset_cli = self.create_client(Trigger, SERVICE_RESET)

        self.recorder = RunRecorder(self.run_dir, self.trainer, record_every=p["record_every"],
                                    sources=sources)
        self._batch: Batch | None = None
        self._phase = "idle"           # idle | resetting | calling | running | pause
        self._deadline = float("inf")
        self._recall_at: float | None = None
        self._resume_at = 0.0
        self._refusal = ""
        self._deployed = 0
        self._t0 = time.monotonic()
        self._t_batch = self._t0
        self.status = "waiting"
        self._timer = self.create_timer(TICK, self._on_tick, clock=steady_clock())
        self.get_logger().info(
            f"run {self.run_id}: scenario {s.name}, base law {law.kind}, seed "
            f"{self.trainer.seed}, K={self.trainer.K}, N={self.trainer.config.samples}, "
            f"T={self.T}; writing {self.run_dir}; waiting for the simulator and the "
            f"controllers of {list(self.robots)}")

    # ----- the state machine -----------------------------------------------------------------
    def _missing_peers(self) -> list[str]:
        missing = []
        if not (self._run_cli.service_is_ready() and self._reset_cli.service_is_ready()):
            missing.append(f"the simulator's services {SERVICE_RUN_BATCH} and {SERVICE_RESET} "
                           f"are not available")
        elif (self._batch_pub.get_subscription_count() == 0
              or self._traj_sub.get_publisher_count() == 0):
            missing.append(f"the simulator is not connected on {TOPIC_BATCH} and "
                           f"{TOPIC_TRAJECTORY}")
        robots = [r for r, pub in zip(self.robots, self._ff_pubs)
                  if pub.get_subscription_count() == 0]
        if robots:
            missing.append(f"no controller for {', '.join(robots)} (nothing subscribed to "
                           f"{', '.join(robot_topic(r, 'feedforward') for r in robots)})")
        return missing

    def _on_tick(self) -> None:
        if self.done:
            self._timer.cancel()
            return
        now = time.monotonic()
        if self.status == "waiting":
            missing = self._missing_peers()
            if not missing:
                self.status = "training"
                self.get_logger().info("simulator and controllers connected: training")
                self._next_batch()
            elif now - self._t0 > self.startup_timeout:
                self._fail(f"startup timeout after {self.startup_timeout} s: "
                           + "; ".join(missing))
            return
        if self._phase in ("resetting", "calling", "running") and now > self._deadline:
            said = f" (the simulator said: {self._refusal})" if self._phase == "calling" else ""
            self._try_failed(f"no trajectory within batch_timeout = {self.batch_timeout} s"
                             + said)
        elif self._phase == "calling" and self._recall_at is not None and now >= self._recall_at:
            self._recall_at = None
            self._call_run_batch()
        elif self._phase == "pause" and now >= self._resume_at:
            self._next_deployment()

    def _next_batch(self) -> None:
        with single_threaded_blas():
            batch = self.trainer.ask()
        self._begin(batch)

    def _begin(self, batch: Batch) -> None:
        self._batch = batch
        self.book.begin(batch.index, batch.size)
        self._t_batch = time.monotonic()
        self._send()

    def _send(self) -> None:
        """Publish the feedforward slices and the spec of the current try, then start it."""
        b = self._batch
        law = self.trainer.law
        for r, pub in enumerate(self._ff_pubs):
            kff_r = np.ascontiguousarray(b.kff[:, :, 2 * r:2 * r + 2])
            pub.publish(to_msg(*pack(self.run_id, b.index, 0, kff_r, LABELS_FEEDFORWARD,
                                     aux=(law.code, law.gain))))
        spec = BatchSpec(self.run_id, b.index, self.book.attempt, b.size, b.n_samples,
                         self.trainer.seed, self.fingerprint)
        self._batch_pub.publish(to_msg(*pack_spec(spec)))
        self._deadline = time.monotonic() + self.batch_timeout
        self._refusal = ""
        self._call_run_batch()

    def _call_run_batch(self) -> None:
        self._phase = "calling"
        ident = self.book.identity()
        future = self._run_cli.call_async(Trigger.Request())
        future.add_done_callback(lambda f, ident=ident: self._on_run_reply(ident, f))

    def _on_run_reply(self, ident, future) -> None:
        if self.done or ident != self.book.identity() or self._phase != "calling":
            return
        try:
            reply = future.result()
        except Exception as e:  # noqa: BLE001 - any failure of the call is a refusal
            reply, self._refusal = None, f"{type(e).__name__}: {e}"
        if reply is not None and reply.success:
            self._phase = "running"
            self.get_logger().debug(reply.message)
            return
        if reply is not None:
            self._refusal = reply.message
        self._recall_at = time.monotonic() + RECALL_DELAY

    def _on_status(self, msg) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        if self.done or not isinstance(event, dict) or not self.book.matches_event(event):
            return
        kind = event.get("event")
        if kind == "timeout" and self._phase in ("calling", "running"):
            self._try_failed(f"simulator step timeout at step {event.get('step')}: "
                             f"{event.get('reason', 'missing ' + str(event.get('missing')))}")
        elif kind == "refused":
            self._fail(f"the simulator refused batch {self.book.batch}: {event.get('reason')}")

    def _try_failed(self, reason: str) -> None:
        self._phase, self._recall_at = "idle", None
        if self.status == "deploying":
            self.get_logger().warning(f"deployment rollout {self._deployed} failed: {reason}")
            self._pause()
            return
        batch = self.book.batch
        if not self.book.fail(reason):
            self._fail(f"batch {batch} failed {self.book.tries} time(s), giving up "
                       f"(max_retries = {self.book.max_retries}): {self.book.summary()}")
            return
        self.get_logger().warning(f"batch {batch} try {self.book.attempt} failed: {reason}; "
                                  f"retry {self.book.attempt} of {self.book.max_retries}")
        self._phase = "resetting"
        self._deadline = time.monotonic() + self.batch_timeout
        ident = self.book.identity()
        future = self._reset_cli.call_async(Trigger.Request())
        future.add_done_callback(lambda f, ident=ident: self._after_reset(ident))

    def _after_reset(self, ident) -> None:
        if not self.done and ident == self.book.identity() and self._phase == "resetting":
            self._send()

    def _on_trajectory(self, msg) -> None:
        got = decode(msg)
        if got is None or self.done or self._batch is None:
            self.ignored += 1
            return
        header, payload = got
        if not self.book.expects(header, self.T) or self._phase not in ("calling", "running"):
            self.ignored += 1
            return
        try:
            if payload.shape != (self._batch.size, 2 * self.T + 1, self.n):
                raise ProtocolError(f"trajectory of shape {payload.shape}, expected "
                                    f"({self._batch.size}, {2 * self.T + 1}, {self.n})")
            x, u = split_trajectory(payload, self.T)
        except ProtocolError as e:
            self._try_failed(str(e))
            return
        self._phase = "idle"
        if self.status == "deploying":
            self._report_deployment(x, u)
            return
        batch = self._batch
        try:
            with single_threaded_blas():     # no spinning BLAS threads beside the lockstep
                entry = self.trainer.tell(batch, x, u)
                self.recorder.on_entry(self.trainer, batch, x, u, entry)
        except Exception as e:  # noqa: BLE001 - stop the run cleanly, whatever went wrong
            self._fail(f"batch {batch.index}: {type(e).__name__}: {e}")
            return
        self._report(entry, batch)
        if self.trainer.done:
            self._finish()
        else:
            self._next_batch()

    # ----- progress --------------------------------------------------------------------------
    def _report(self, entry: dict, batch: Batch) -> None:
        wall = time.monotonic() - self._t_batch
        progress = {"run": self.run_id, "iteration": entry["iteration"],
                    "iterations": self.trainer.K, "batch": batch.index, "cost": entry["cost"],
                    "robustness": entry["robustness"], "lam": entry["lam"],
                    "satisfied": entry["robustness"] >= self.scenario.rho_min,
                    "tries": self.book.tries, "batch_wall_s": wall, "wall_s": entry["wall_s"]}
        self._progress_pub.publish(String(data=json.dumps(progress)))
        self._cost_pub.publish(Float64(data=float(entry["cost"])))
        self._rho_pub.publish(Float64(data=float(entry["robustness"])))
        self._lam_pub.publish(Float64(data=float(entry["lam"])))
        self.get_logger().info(
            f"iteration {entry['iteration']}/{self.trainer.K}: cost {entry['cost']:.4f}, "
            f"robustness {entry['robustness']:.4f}, lam {entry['lam']:.4g} "
            f"(batch of {batch.size} in {wall:.2f} s)")

    def _finish(self) -> None:
        self.close_run("finished")
        last = self.trainer.history[-1]
        self.get_logger().info(
            f"training finished: cost {last['cost']:.4f}, robustness {last['robustness']:.4f} "
            f"(rho_min {self.scenario.rho_min}); wrote {self.run_dir}")
        if self.deploy:
            self.status = "deploying"
            self._next_deployment()
            return
        self.status = "finished"
        self._end("finished")

    def _fail(self, reason: str) -> None:
        if self.done:
            return
        self.error = reason
        self.status = "failed"
        self.get_logger().error(f"run {self.run_id} stops: {reason}")
        self.close_run("failed")
        self._end("failed")

    def _end(self, status: str) -> None:
        self.done = True
        self._phase = "idle"
        self._timer.cancel()
        if not self.finished.done():
            self.finished.set_result(status)

    def close_run(self, status: str = "interrupted") -> None:
        """Write the final ``theta.npz`` and ``summary.json`` once (idempotent)."""
        if self.recorder is not None and not self._closed:
            self._closed = True
            self.recorder.close(status)
            if status not in ("finished", "failed") and not self.done:
                self.status = status

    # ----- deployment ------------------------------------------------------------------------
    def _next_deployment(self) -> None:
        theta = self.trainer.pi2.theta[None].copy()
        self._deployed += 1
        self._begin(Batch(index=self.trainer.K + 1 + self._deployed, theta=theta,
                          kff=np.cumsum(theta, axis=1), n_samples=1, lam=0.0))

    def _pause(self) -> None:
        self._phase = "pause"
        self._resume_at = time.monotonic() + self.deploy_pause

    def _report_deployment(self, x: np.ndarray, u: np.ndarray) -> None:
        s = self.scenario
        rho_psi = s.task.psi_robustness(x)
        rho = float(s.task.robustness(rho_psi=rho_psi)[0])
        cost = float(s.cost(x, u, rho_psi=rho_psi)[0])
        self._progress_pub.publish(String(data=json.dumps(
            {"run": self.run_id, "deployment": self._deployed, "batch": self.book.batch,
             "cost": cost, "robustness": rho, "satisfied": rho >= s.rho_min,
             "noise": s.has_noise})))
        self._cost_pub.publish(Float64(data=cost))
        self._rho_pub.publish(Float64(data=rho))
        self.get_logger().info(f"deployment {self._deployed}: cost {cost:.4f}, robustness "
                               f"{rho:.4f}")
        self._pause()


def main(args=None) -> int:
    rclpy.init(args=args)
    try:
        node = LearnerNode()
    except (ParameterException, ValueError) as e:
        report_refusal("learner", e)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin_until_future_complete(node, node.finished)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.close_run("interrupted")
        node.destroy_node()
        rclpy.try_shutdown()
    if node.status in ("finished", "deploying"):
        return 0
    return 130 if node.status == "interrupted" else 1


if __name__ == "__main__":
    raise SystemExit(main())

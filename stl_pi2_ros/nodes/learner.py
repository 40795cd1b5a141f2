"""The learner node: PI^2 training (``runner.Trainer``) with the rollouts done by the graph.

A thin adapter around ``learner_machine.LearnerMachine``, which holds the whole loop, its
states (waiting, running, retrying, deploying, finished, failed) and its timeouts: this node
turns messages, service replies and a wall-clock timer into the machine's ``on_*`` calls, and
does what the machine asks (``LearnerIO``): publish a try's messages, call
``P/simulator/run_batch`` and ``P/simulator/reset`` (``call_async``), record, report
progress. The run directory is the one ``stl-pi2 train`` writes (``runlog.RunRecorder``),
and ``summary.json`` also says ``learning`` and ``shards``.

``learning``: ``central`` (the learner samples every robot's parameters and sends each
robot its feedforward ``(B, T, 2)`` on ``P/<robot>/feedforward``) or ``robots`` (each robot's
controller owns its exploration block; the learner sends the ``N`` weights of each iteration
on ``P/learner/update`` and gathers the robots' ``theta`` from ``P/<robot>/block``).
``shards``: the batch's rows are split across ``S`` simulators in ``/shard_0..S-1`` (each
with its own controllers); ``S = 1`` uses the topics without a prefix.

The method is the scenario's: ``seed``, ``iterations``, ``samples``, ``base_law`` and
``record_every`` take the scenario's values unless given explicitly (``-p``, a params file,
a launch argument), and ``summary.json`` says which were (``settings``).

Everything is driven by callbacks and one wall-clock timer, never a blocking call, so the
node works in any executor (also together with the other nodes in one process). ``done``,
``status`` and ``error`` tell how it ended; ``finished`` is a future that completes then.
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

from ..core.control_laws import LAW_CODES
from ..core.options import Learning
from ..errors import ConfigError
from ..scenario import yaml12
from ..graph.learner_machine import LearnerMachine, Status, Try
from ..graph.protocol import (
    LEAF_BLOCK,
    LEAF_FEEDFORWARD,
    LEAF_RESTORE,
    LEAF_STATUS,
    SERVICE_RESET,
    SERVICE_RUN_BATCH,
    TOPIC_BATCH,
    TOPIC_STATUS,
    TOPIC_TRAJECTORY,
    TOPIC_UPDATE,
    BatchSpec,
    BlockReport,
    BlockRestore,
    Feedforward,
    ProtocolError,
    RobotUpdate,
    Trajectory,
    check_seed,
    encode,
    relative,
    restore_payload,
    scenario_fingerprint,
    split_block,
    split_trajectory,
)
from ..training.runlog import RunRecorder
from ..training.runner import Trainer
from ..graph.shards import shard_prefix
from ..signals import install_deferrable_sigint
from .common import (
    EVENTS_QOS,
    LATCHED_QOS,
    TRAJECTORY_QOS,
    SECONDS,
    CheckedParameters,
    Range,
    declare_executor,
    declare_scenario,
    decode,
    ignore_further_interrupts,
    make_executor,
    one_of,
    report_refusal,
    spin_while,
    steady_clock,
    to_msg,
)

#: Period of the wall-clock timer that drives the state machine (seconds).
TICK = 0.02


def explicit_cov_structure(scenario) -> str | None:
    """The ``pi2.cov_structure`` written in the scenario's file, or None."""
    try:
        d = yaml12.load_file(scenario.source) or {}
        return (d.get("pi2") or {}).get("cov_structure")
    except (OSError, TypeError, AttributeError, ConfigError):
        return None


class LearnerNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``."""

    def __init__(self, node_name: str = "learner", **kwargs):
        super().__init__(node_name, **kwargs)
        self.finished = Future()
        self.recorder: RunRecorder | None = None
        self.machine: LearnerMachine | None = None
        self._closed = False
        self._early_status = "starting"
        try:
            self._setup()
        except BaseException:
            self.close("failed")
            self.destroy_node()
            raise

    # ----- what tests and main() look at -----------------------------------------------------
    @property
    def status(self) -> str:
        return self.machine.status if self.machine is not None else self._early_status

    @property
    def done(self) -> bool:
        return self.machine is not None and self.machine.done

    @property
    def error(self) -> str | None:
        return None if self.machine is None else self.machine.error

    @property
    def book(self):
        return self.machine.book

    # ----- construction ----------------------------------------------------------------------
    def _declare(self) -> dict:
        params = CheckedParameters(self)
        p = {}
        p["scenario"], s = declare_scenario(params)
        self.scenario = s
        declare_executor(params)
        p["seed"] = params.declare_given(
            "seed", 0, "Seed of the parameter samples and the process noise (0 <= seed < 2^53)",
            bounds=Range(0, 2 ** 53 - 1))
        p["iterations"] = params.declare_given(
            "iterations", s.pi2.iterations, "PI^2 iterations K (default: the scenario's)",
            bounds=Range(1))
        p["samples"] = params.declare_given(
            "samples", s.pi2.samples, "Samples N per iteration (default: the scenario's)",
            bounds=Range(2))
        p["base_law"] = params.declare_given(
            "base_law", s.base_law.kind,
            f"Base law, one of {sorted(LAW_CODES)} (default: the scenario's)",
            check=one_of(sorted(LAW_CODES)))
        p["learning"] = params.declare(
            "learning", Learning.CENTRAL.value, "Where PI^2's samples live: central (the learner "
            "samples and sends every robot its feedforward) or robots (each controller owns its "
            "robot's exploration block; the learner sends the N weights per iteration; "
            "implies pi2.cov_structure: per_robot)",
            check=one_of(Learning.choices()))
        p["shards"] = params.declare(
            "shards", 1, "Simulators S the rollouts of each batch are split across, in "
            "namespaces /shard_0 .. /shard_{S-1} (1: no namespace)", bounds=Range(1))
        p["out_dir"] = params.declare(
            "out_dir", "", "Run directory (summary.json, theta.npz, episodes/); empty: "
            "runs/<scenario>-<base_law>-s<seed> in the working directory")
        p["record_every"] = params.declare_given(
            "record_every", s.record_every, "Record iterations 0, 1, every E-th and the last "
            "(-1: none; default: the scenario's recording.every)", bounds=Range(-1))
        p["run_id"] = params.declare(
            "run_id", 0, "Run id in every message (1 .. 2^31-1); 0: a random one",
            bounds=Range(0, 2 ** 31 - 1))
        p["startup_timeout"] = params.declare(
            "startup_timeout", 30.0, "Wall seconds to wait for the simulators and every "
            "controller before giving up", read_only=False, bounds=SECONDS,
            apply=lambda v: self._set("startup_timeout", v))
        p["batch_timeout"] = params.declare(
            "batch_timeout", 120.0, "Wall seconds one try of a batch may take before it is "
            "retried", read_only=False, bounds=SECONDS,
            apply=lambda v: self._set("batch_timeout", v))
        p["report_timeout"] = params.declare(
            "report_timeout", 5.0, "Wall seconds to wait for every controller's block report "
            "before a batch (learning: robots); then the try fails naming the robots",
            read_only=False, bounds=SECONDS, apply=lambda v: self._set("report_timeout", v))
        p["max_retries"] = params.declare(
            "max_retries", 2, "Tries of a failed batch after the first, before the run stops "
            "as failed", read_only=False, bounds=Range(0),
            apply=lambda v: self._set("max_retries", v))
        p["resume"] = params.declare(
            "resume", False, "Continue the interrupted run of out_dir from its last complete "
            "iteration (its checkpoint.npz; the same scenario and settings, else refused), "
            "as stl-pi2 train --resume does; with learning: robots every controller gets its "
            "block back from the checkpoint")
        p["deploy"] = params.declare(
            "deploy", False, "After training, keep running the final mean policy with process "
            "noise (one rollout at a time) for inspection")
        p["deploy_pause"] = params.declare(
            "deploy_pause", 1.0, "Wall seconds between two deployment rollouts",
            read_only=False, bounds=Range(0.0),
            apply=lambda v: self._set("deploy_pause", v))
        self._given = params.given
        return p

    def _set(self, name: str, value) -> None:
        if self.machine is not None:
            setattr(self.machine, name, value)

    def _explicit(self, names) -> dict:
        """``{name: "parameter"}`` for the parameters given explicitly (``-p``, params file,
        launch argument, ``parameter_overrides``) rather than defaulted to the scenario's.
        """
        return {name: "parameter" for name in names if name in self._given}

    def _setup(self) -> None:
        p = self._declare()
        s = self.scenario
        sources = self._explicit(("seed", "iterations", "samples", "base_law", "record_every"))
        override = {k: p[k] for k in ("iterations", "samples") if k in sources}
        try:
            self.trainer = Trainer(s, base_law=p["base_law"] if "base_law" in sources else None,
                                   seed=p["seed"], learning=p["learning"],
                                   explicit_cov_structure=explicit_cov_structure(s), **override)
        except ConfigError as e:
            raise ParameterException(f"{e} (scenario file {s.source})",
                                     ["learning", "iterations", "samples", "base_law"]) from None
        self.learning, self.S = self.trainer.learning, p["shards"]
        # the next batch's normals are drawn while the graph runs this one (the same numbers;
        # with learning:=robots the robots sample and there is nothing to draw)
        self.trainer.pi2.prefetch(True)
        self.run_id = p["run_id"] or random.SystemRandom().randrange(1, 2 ** 31)
        self.fingerprint = scenario_fingerprint(s)
        self.robots = s.robots
        self.T, self.n = s.T, s.n
        law = self.trainer.law
        self.run_dir = Path(p["out_dir"] or f"runs/{s.name}-{law.kind}-s{self.trainer.seed}")

        remote = self.learning is Learning.ROBOTS
        self._prefixes = [shard_prefix(k, self.S) for k in range(self.S)]
        self._spec_pubs, self._ff_pubs, self._update_pubs = [], [], []
        self._traj_subs, self._block_subs, self._run_clis, self._reset_clis = [], [], [], []
        self._restore_pubs = []
        for k, P in enumerate(self._prefixes):
            # a shard's names, relative to this node's namespace (the root): P/learner/batch,
            # P/simulator/trajectory, P/<robot>/feedforward, ... (protocol.relative)
            self._spec_pubs.append(self.create_publisher(
                Float64MultiArray, relative(TOPIC_BATCH, P), LATCHED_QOS))
            if remote:
                self._update_pubs.append(self.create_publisher(
                    Float64MultiArray, relative(TOPIC_UPDATE, P), LATCHED_QOS))
                self._block_subs.append([self.create_subscription(
                    Float64MultiArray, relative(f"/{r}/{LEAF_BLOCK}", P),
                    lambda m, k=k: self._on_block(k, m), LATCHED_QOS) for r in self.robots])
                self._restore_pubs.append([self.create_publisher(
                    Float64MultiArray, relative(f"/{r}/{LEAF_RESTORE}", P), LATCHED_QOS)
                    for r in self.robots])
            else:
                self._ff_pubs.append([self.create_publisher(
                    Float64MultiArray, relative(f"/{r}/{LEAF_FEEDFORWARD}", P), LATCHED_QOS)
                    for r in self.robots])
            self._traj_subs.append(self.create_subscription(
                Float64MultiArray, relative(TOPIC_TRAJECTORY, P),
                lambda m, k=k: self._on_trajectory(k, m), TRAJECTORY_QOS))
            self.create_subscription(String, relative(TOPIC_STATUS, P),
                                     lambda m, k=k: self._on_status(k, m), EVENTS_QOS)
            for r in self.robots:
                self.create_subscription(String, relative(f"/{r}/{LEAF_STATUS}", P),
                                         lambda m, k=k: self._on_controller_status(k, m),
                                         EVENTS_QOS)
            self._run_clis.append(self.create_client(Trigger, relative(SERVICE_RUN_BATCH, P)))
            self._reset_clis.append(self.create_client(Trigger, relative(SERVICE_RESET, P)))
        # the run's own topics: node-relative, /learner/*
        self._progress_pub = self.create_publisher(String, "~/progress", EVENTS_QOS)
        self._cost_pub = self.create_publisher(Float64, "~/cost", EVENTS_QOS)
        self._rho_pub = self.create_publisher(Float64, "~/robustness", EVENTS_QOS)
        self._lam_pub = self.create_publisher(Float64, "~/lam", EVENTS_QOS)
        self._run_pub = self.create_publisher(String, "~/run", LATCHED_QOS)
        self._run_pub.publish(String(data=json.dumps(
            {"run": self.run_id, "scenario": s.name, "scenario_file": str(s.source),
             "fingerprint": self.fingerprint, "learning": self.learning, "shards": self.S,
             "seed": self.trainer.seed, "robots": list(self.robots),
             # new for every learner process: tells a restart with a fixed run_id from a replay
             "session": random.SystemRandom().randrange(1, 2 ** 53)})))

        try:
            self.recorder = RunRecorder(self.run_dir, self.trainer,
                                        record_every=p["record_every"], sources=sources,
                                        extra={"learning": self.learning, "shards": self.S},
                                        resume=p["resume"])
        except ConfigError as e:
            raise ParameterException(str(e), ["resume", "out_dir"]) from None
        self.machine = LearnerMachine(
            self.trainer, self, run=self.run_id, shards=self.S, clock=time.monotonic,
            startup_timeout=p["startup_timeout"], batch_timeout=p["batch_timeout"],
            max_retries=p["max_retries"], deploy=p["deploy"], deploy_pause=p["deploy_pause"],
            report_timeout=p["report_timeout"])
        self._timer = self.create_timer(TICK, self._on_tick, clock=steady_clock())
        self.get_logger().info(
            f"run {self.run_id}: scenario {s.name}, base law {law.kind}, seed "
            f"{self.trainer.seed}, K={self.trainer.K}, N={self.trainer.config.samples}, "
            f"T={self.T}, learning {self.learning}, {self.S} shard(s); writing {self.run_dir}; "
            f"waiting for the simulators and the controllers of {list(self.robots)}")

    # ----- ROS -> machine --------------------------------------------------------------------
    def _on_tick(self) -> None:
        self.machine.tick()
        self._check_done()

    def _check_done(self) -> None:
        if self.machine.done and not self.finished.done():
            self._timer.cancel()
            self.finished.set_result(self.machine.status)

    def _on_trajectory(self, shard: int, msg) -> None:
        h, payload = decode(Trajectory, msg)
        if h is None:
            self.machine.ignored += 1
            return
        try:
            x, u = split_trajectory(payload, self.T)
            if x.shape[2] != self.n:
                raise ProtocolError(f"trajectory of {x.shape[2]} states, expected {self.n}")
        except ProtocolError as e:
            self.get_logger().warning(f"ignoring a trajectory of shard {shard}: {e}")
            self.machine.ignored += 1
            return
        self.machine.on_trajectory(shard, h, x, u)
        self._check_done()

    def _on_block(self, shard: int, msg) -> None:
        h, payload = decode(BlockReport, msg)
        if h is None:
            self.machine.ignored += 1
            return
        try:
            theta, cov = split_block(payload, self.T)
        except ProtocolError:
            self.machine.ignored += 1
            return
        self.machine.on_block(shard, h, theta, cov)
        self._check_done()

    def _on_status(self, shard: int, msg) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        self.machine.on_sim_event(shard, event)
        self._check_done()

    def _on_controller_status(self, shard: int, msg) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(event, dict) or event.get("run") != self.run_id:
            return
        if event.get("event") == "refused":
            self.machine.on_refusal(str(event.get("robot")), str(event.get("reason")))
            self._check_done()
        elif event.get("event") == "lost_state" and event.get("robot") in self.robots:
            self.machine.on_lost_state(shard, self.robots.index(event["robot"]))

    # ----- machine -> ROS (LearnerIO) --------------------------------------------------------
    def peers_missing(self) -> list[str]:
        missing = []
        for k in range(self.S):
            where = f" of shard {k}" if self.S > 1 else ""
            run, reset = self._run_clis[k], self._reset_clis[k]
            if not (run.service_is_ready() and reset.service_is_ready()):
                missing.append(f"the simulator's services {run.service_name} and "
                               f"{reset.service_name} are not available")
            elif (self._spec_pubs[k].get_subscription_count() == 0
                  or self._traj_subs[k].get_publisher_count() == 0):
                missing.append(f"the simulator{where} is not connected on "
                               f"{self._spec_pubs[k].topic_name} and "
                               f"{self._traj_subs[k].topic_name}")
            if self.learning is Learning.ROBOTS:
                lonely = [(r, sub.topic_name) for r, sub in zip(self.robots, self._block_subs[k])
                          if sub.get_publisher_count() == 0]
            else:
                lonely = [(r, pub.topic_name) for r, pub in zip(self.robots, self._ff_pubs[k])
                          if pub.get_subscription_count() == 0]
            robots, topics = [r for r, _ in lonely], [t for _, t in lonely]
            if robots:
                missing.append(f"no controller for {', '.join(robots)}{where} (nothing "
                               f"connected on {', '.join(topics)})")
        return missing

    def send(self, job: Try) -> None:
        b, law, seed = job.batch, self.trainer.law, check_seed(self.trainer.seed)
        for k in job.shards:
            lo, hi = job.bounds[k]
            if self.learning is Learning.ROBOTS:
                up = job.update
                header = RobotUpdate(
                    run=self.run_id, batch=b.index, attempt=job.attempt, first_row=lo,
                    size=hi - lo, batch_size=b.size, draws=job.draws, updates=job.updates,
                    restart=bool(up is not None and up.restart), lam=float(b.lam),
                    law_code=law.code, gain=float(law.gain), seed=seed,
                    fingerprint=self.fingerprint)
                # (N,), or weighting per_robot's (R, N) flattened robot-major: the payload
                # has one axis; each controller takes its row (RobotLearner)
                w = np.zeros(0) if up is None else np.ravel(up.w)
                self._update_pubs[k].publish(to_msg(*encode(header, w)))
            else:
                for r, pub in enumerate(self._ff_pubs[k]):
                    header = Feedforward(run=self.run_id, batch=b.index, robot=r, first_row=lo,
                                         law_code=law.code, gain=float(law.gain),
                                         fingerprint=self.fingerprint)
                    kff_r = np.ascontiguousarray(b.kff[lo:hi, :, 2 * r:2 * r + 2])
                    pub.publish(to_msg(*encode(header, kff_r)))
            spec = BatchSpec(run=self.run_id, batch=b.index, attempt=job.attempt, first_row=lo,
                             size=hi - lo, n_samples=b.n_samples, seed=seed,
                             fingerprint=self.fingerprint,
                             deployment=int(self.trainer.conditions is not None))
            self._spec_pubs[k].publish(to_msg(*encode(spec)))

    def send_restore(self, shard: int, robot: int, batch: int, updates: int, draws: int,
                     size: int, theta, theta_hat, cov, alpha: float) -> None:
        header = BlockRestore(run=self.run_id, batch=batch, updates=updates, robot=robot,
                              draws=draws, batch_size=size, alpha=float(alpha),
                              seed=check_seed(self.trainer.seed), fingerprint=self.fingerprint)
        self._restore_pubs[shard][robot].publish(
            to_msg(*encode(header, restore_payload(theta, cov, theta_hat))))

    def call_run(self, shard: int, ident: tuple) -> None:
        future = self._run_clis[shard].call_async(Trigger.Request())
        future.add_done_callback(lambda f: self._after_run(shard, ident, f))

    def _after_run(self, shard: int, ident: tuple, future) -> None:
        try:
            reply = future.result()
            ok, message = bool(reply.success), reply.message
        except Exception as e:  # noqa: BLE001 - any failure of the call is a refusal
            ok, message = False, f"{type(e).__name__}: {e}"
        if ok:
            self.get_logger().debug(message)
        self.machine.on_run_reply(shard, ident, ok, message)
        self._check_done()

    def call_reset(self, shard: int, ident: tuple) -> None:
        future = self._reset_clis[shard].call_async(Trigger.Request())
        future.add_done_callback(lambda f: (self.machine.on_reset_reply(shard, ident),
                                            self._check_done()))

    def record(self, batch, x, u, entry) -> None:
        self.recorder.on_entry(self.trainer, batch, x, u, entry)

    def progress(self, entry: dict, batch, tries: int, wall_s: float) -> None:
        progress = {"run": self.run_id, "iteration": entry["iteration"],
                    "iterations": self.trainer.K, "batch": batch.index, "cost": entry["cost"],
                    "robustness": entry["robustness"], "lam": entry["lam"],
                    "satisfied": entry["robustness"] >= self.scenario.rho_min,
                    "tries": tries, "batch_wall_s": wall_s, "wall_s": entry["wall_s"],
                    "ignored": self.machine.ignored, "restores": self.machine.restores}
        self._progress_pub.publish(String(data=json.dumps(progress)))
        self._cost_pub.publish(Float64(data=float(entry["cost"])))
        self._rho_pub.publish(Float64(data=float(entry["robustness"])))
        self._lam_pub.publish(Float64(data=float(entry["lam"])))
        self.get_logger().info(
            f"iteration {entry['iteration']}/{self.trainer.K}: cost {entry['cost']:.4f}, "
            f"robustness {entry['robustness']:.4f}, lam {entry['lam']:.4g} "
            f"(batch of {batch.size} in {wall_s:.2f} s)")

    def deployment(self, index: int, x: np.ndarray, u: np.ndarray) -> None:
        s = self.scenario
        rho_psi = s.task.psi_robustness(x)
        rho = float(s.task.robustness(rho_psi=rho_psi)[0])
        cost = float(s.cost(x, u, rho_psi=rho_psi)[0])
        self._progress_pub.publish(String(data=json.dumps(
            {"run": self.run_id, "deployment": index, "batch": self.book.batch,
             "cost": cost, "robustness": rho, "satisfied": rho >= s.rho_min,
             "noise": s.has_noise})))
        self._cost_pub.publish(Float64(data=cost))
        self._rho_pub.publish(Float64(data=rho))
        self.get_logger().info(f"deployment {index}: cost {cost:.4f}, robustness {rho:.4f}")

    def close(self, status: str) -> None:
        """Write the final ``theta.npz`` and ``summary.json`` once (idempotent)."""
        if self.recorder is not None and not self._closed:
            self._closed = True
            self.trainer.pi2.prefetch(False)
            self.recorder.close(status)
            if status == "finished":
                self.get_logger().info(f"wrote {self.run_dir}")

    def log(self, level: str, text: str) -> None:
        # one call site per severity: rclpy's logger refuses to change it at one call site
        logger = self.get_logger()
        if level == "error":
            logger.error(text)
        elif level == "warning":
            logger.warning(text)
        elif level == "debug":
            logger.debug(text)
        else:
            logger.info(text)

    def close_run(self, status: str = "interrupted") -> None:
        """On shutdown: an unfinished run is closed as ``interrupted``."""
        if self.machine is not None:
            self.machine.interrupt()
        self.close(status)


def main(args=None) -> int:
    # before rclpy.init, which chains to the handler it finds: a SIGINT waits for the episode
    # step being written (stl_pi2_ros.signals)
    install_deferrable_sigint()
    rclpy.init(args=args)
    try:
        node = LearnerNode()
    except (ParameterException, ValueError) as e:
        report_refusal("learner", e)
        rclpy.try_shutdown()
        return 2
    executor = make_executor(node.get_parameter("executor").value, logger=node.get_logger())
    try:
        executor.add_node(node)
        spin_while(executor, node.context, lambda: not node.finished.done())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ignore_further_interrupts()
        node.close_run("interrupted")
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    if node.status in (Status.FINISHED, Status.DEPLOYING):
        return 0
    return 130 if node.status is Status.INTERRUPTED else 1


if __name__ == "__main__":
    raise SystemExit(main())

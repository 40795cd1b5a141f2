r"""The replanner: receding-horizon PI^2 of a deployment's remaining feedforward, on ROS topics.

Subscribes to every robot's pose (``/<robot>/pose`` or ``/<robot>/odom``, as the monitor: the
true poses, ``<robot>.pose_type``), to the inputs the controllers sent
(``/<robot>/policy_input``) and to ``/deploy/start``, and publishes each plan on
``/deploy/plan`` (``std_msgs/Float64MultiArray``, latched: reliable and transient-local),
encoded as ``graph.protocol.PlanHeader``: the plan id, the first step it applies to, the step
of the pose it planned from, its stamp and the scenario's fingerprint in the header, then the
``(T - first_step, m)`` feedforward with ``layout.dim`` labelled ``step`` and ``input``. The
``deploy_controller``\\ s follow it (``deploy.PlanBook``: at step boundaries; a late plan from
the current step; a replanner that stops leaves them on its last plan).

Before the start it runs one longer cycle from the measured start (the robots wait for it):
it says ``/deploy/ready`` (``frame_id`` ``replanner``) once that plan is out and acknowledged
by every controller that subscribes, and the plant (``wait_for_replanner: true``) starts
only then. In lockstep (``sync: true``, sim time) it acknowledges every step on
``/deploy/replanner_ack`` once it has done that step's work, and the plant waits for it, so
that a plan is with the controllers before the poses of its first step exist: the deployment
then reproduces ``stl-pi2 evaluate RUN --replan`` for the same ``seed`` exactly.

Parameters: ``replan_period``, ``replan_iterations``, ``replan_samples``, ``replan_delay``,
``replan_cov``, ``replan_margin``, ``replan_lam``, ``replan_initial_iterations``,
``replan_initial_cov``, ``replan_refine_iterations`` (as ``deploy.ReplanSettings`` and
``stl-pi2 evaluate --replan-...``;
``replan_cov``, ``replan_lam`` and ``replan_initial_cov`` 0, ``replan_margin`` and
``replan_delay`` negative for their derived defaults:
``replan_delay`` 0.05 s in lockstep, 0.1 s in real time), ``replan_budget`` (real time only:
a cycle starts no iteration that would end after it, counted from its scheduled step, and
hands on its best plan; 0: 0.8 ``replan_delay``), ``sample_grace`` (real time: as the
monitor's),
``seed`` (the random streams: those of run 0 of ``stl-pi2 evaluate --seed``), ``latency`` (the
controllers' latency, seconds: the replanner plans with it, from the poses the controllers
have), ``sync``, ``look_ahead``, the pose inputs and the pose filter's.

The protocol (the trace by step, when a cycle is due, stamps, first steps, acknowledgements)
is ``deploy.ReplanLoop``'s; the cycles ``deploy.Replanner``'s. A cycle runs inside a callback:
the poses and inputs that come meanwhile wait in KEEP_ALL queues.
"""

from __future__ import annotations

from geometry_msgs.msg import Vector3Stamped
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, Header

from ..deploy.plant import latency_steps
from ..deploy.replan import (BUDGET_FACTOR, DELAY_REAL_TIME, DELAY_VIRTUAL, MARGIN_FACTOR,
                             ReplanSettings, Replanner)
from ..deploy.replan_loop import ReplanLoop
from ..graph.protocol import scenario_fingerprint
from .common import CheckedParameters, Range, declare_executor, spin_node, stamp, steady_clock
from .deploy_common import (
    INPUT_LEAF,
    KEEP_ALL_QOS,
    NON_NEGATIVE,
    PLAN_QOS,
    POSE_QOS,
    POSITIVE,
    READY_QOS,
    REPLANNER,
    START_QOS,
    StepTimer,
    TOPIC_PLAN,
    TOPIC_READY,
    TOPIC_REPLANNER_ACK,
    TOPIC_START,
    declare_pose_filter,
    declare_pose_inputs,
    declare_run,
    declare_sample_grace,
    plan_message,
    subscribe_poses,
    time_ns,
    warn_rejections,
    whole_steps,
)

#: Wall seconds to wait for every controller to acknowledge a plan (lockstep, pre-start).
ACK_TIMEOUT = 5.0


def declare_settings(params) -> ReplanSettings:
    """Declare the ``replan_*`` parameters; return them as ``ReplanSettings`` (checked again)."""
    d = ReplanSettings()
    cov = params.declare("replan_cov", 0.0, "Per-step covariance of the sampled increments; "
                         "0: the scenario's pi2.cov_init / 10", bounds=NON_NEGATIVE)
    lam = params.declare("replan_lam", 0.0, "Penalty weight of the constraint; 0: 100 times "
                         "the scenario's pi2.lam_end", bounds=NON_NEGATIVE)
    margin = params.declare("replan_margin", -1.0, f"Plan for rho >= rho_min + this margin; "
                            f"negative: {MARGIN_FACTOR:g} rho_min (ReplanSettings' default)")
    delay = params.declare("replan_delay", -1.0, f"Seconds from the poses a cycle plans "
                           f"from to its plan's first step (rounded up to whole steps, at "
                           f"least one); negative: {DELAY_VIRTUAL:g} s in lockstep, "
                           f"{DELAY_REAL_TIME:g} s in real time")
    initial_cov = params.declare("replan_initial_cov", 0.0, "Per-step covariance of the "
                                 "pre-start cycle's samples; 0: the scenario's pi2.cov_init / 3",
                                 bounds=NON_NEGATIVE)
    budget = params.declare("replan_budget", 0.0, f"Real time: seconds a cycle may iterate, "
                            f"then it hands on its best plan; 0: {BUDGET_FACTOR:g} "
                            f"replan_delay", bounds=NON_NEGATIVE)
    return ReplanSettings(
        replan_period=params.declare("replan_period", d.replan_period, "Seconds between "
                                     "cycles (rounded to whole steps, at least one)",
                                     bounds=POSITIVE),
        replan_iterations=params.declare("replan_iterations", d.replan_iterations,
                                         "PI^2 iterations per cycle", bounds=Range(1)),
        replan_samples=params.declare("replan_samples", d.replan_samples, "Rollouts per "
                                      "iteration", bounds=Range(2)),
        replan_delay=delay if delay >= 0 else None,
        replan_cov=cov if cov > 0 else None,
        replan_margin=margin if margin >= 0 else None,
        replan_lam=lam if lam > 0 else None,
        replan_budget=budget if budget > 0 else None,
        replan_initial_cov=initial_cov if initial_cov > 0 else None,
        replan_initial_iterations=params.declare(
            "replan_initial_iterations", d.replan_initial_iterations, "Iterations of the "
            "cycle before the start, from the measured start", bounds=Range(1)),
        replan_refine_iterations=params.declare(
            "replan_refine_iterations", d.replan_refine_iterations, "Iterations of the "
            "pre-start cycle's refinement (covariance halved after each that finds nothing "
            "better); 0: none", bounds=Range(0)))


class ReplannerNode(Node):
    """See the module docstring. Keyword arguments go to ``rclpy.node.Node``.

    Attributes for inspection (and tests): ``loop`` (the ``ReplanLoop``), ``published``
    (plans sent).
    """

    def __init__(self, node_name: str = "replanner", **kwargs):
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
        settings = declare_settings(params)
        seed = params.declare("seed", 0, "Seed of the cycles' random streams (those of run 0 "
                              "of 'stl-pi2 evaluate --replan --seed')", bounds=Range(0))
        latency = params.declare(
            "latency", 0.0, "The controllers' latency (seconds, a whole number of steps d): "
            "a command of step k sees the state of step k - d; the cycles plan with it",
            check=whole_steps(s.dt))
        sync = params.declare("sync", False, "Lockstep with a plant: a cycle runs when its "
                              "step's poses and inputs are in, and every step is "
                              f"acknowledged on {TOPIC_REPLANNER_ACK}")
        look_ahead = params.declare(
            "look_ahead", 0.0, "Distance (m) ahead of each pose of the task point: the "
            "controllers' look_ahead for unicycles, 0.0 for holonomic robots",
            bounds=NON_NEGATIVE)
        max_linear = params.declare("max_linear", 1.0, "The fastest a robot moves (m/s), for "
                                    "the jump rule of the pose filter", bounds=POSITIVE)
        inputs = declare_pose_inputs(params, s.robots)
        reliability = params.declare(
            "pose_reliability", "reliable", "QoS reliability of the pose subscriptions: "
            "'reliable' (every pose kept until read, also during a cycle) or 'best_effort'",
            check=lambda v: None if v in POSE_QOS else f"expected one of {sorted(POSE_QOS)}")
        topics = {r: inputs[r][1] for r in s.robots}
        replanner = Replanner(s, run.law, run.kff, settings, seed=seed, run=0,
                              learning=run.summary.get("learning", "central"),
                              latency_steps=latency_steps(latency, s.dt), real_time=not sync)
        self.loop = ReplanLoop(replanner, sync=sync, look_ahead=look_ahead,
                               pose_filter=declare_pose_filter(params, s.robots, topics,
                                                               max_linear),
                               sample_grace=declare_sample_grace(params))
        self.sync = sync
        self.fingerprint = scenario_fingerprint(s)
        self.published = 0
        self._cut_reported = False
        self.ready_sent = False
        self._plan_pub = self.create_publisher(Float64MultiArray, TOPIC_PLAN, PLAN_QOS)
        self._ready_pub = self.create_publisher(Header, TOPIC_READY, READY_QOS)
        self._ack_pub = self.create_publisher(Header, TOPIC_REPLANNER_ACK, KEEP_ALL_QOS) \
            if sync else None
        pose_qos = KEEP_ALL_QOS if reliability == "reliable" else POSE_QOS[reliability]
        self._subs = subscribe_poses(self, inputs, s.robots, self._on_pose, pose_qos)
        self._subs += [self.create_subscription(
            Vector3Stamped, f"/{r}/{INPUT_LEAF}", lambda m, r=r: self._on_input(r, m),
            KEEP_ALL_QOS) for r in s.robots]
        self.create_subscription(Header, TOPIC_START, self._on_start, START_QOS)
        self._ticks = StepTimer(self, s.dt, self._poll)
        # wall clock: before a lockstep start the plant's /clock stands still
        self.create_timer(0.05, self._poll_before_start, clock=steady_clock())
        self.get_logger().info(
            f"replanning {s.name} of {run.run_dir} every {replanner.period} step(s), plans "
            f"from k + {replanner.delay}, {settings.replan_iterations} x "
            f"{settings.replan_samples} rollouts ({settings.replan_initial_iterations} + "
            f"{settings.replan_refine_iterations} before the start), latency "
            f"{replanner.latency} step(s), seed {seed}, "
            f"{'lockstep' if sync else 'real time'}; waiting for the poses")

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    # ----- events ----------------------------------------------------------------------------
    def _on_start(self, msg: Header) -> None:
        t0 = time_ns(msg.stamp)
        if self.loop.on_start(t0):
            self.get_logger().info(f"start at t0 = {t0 / 1e9:.3f} s")
            if not self.sync:
                self._ticks.start_at(t0)
            self._poll()

    def _on_pose(self, robot, x, y, yaw, stamp_ns, frame_id) -> None:
        taken = self.loop.on_pose(robot, x, y, yaw, stamp_ns, self._now(), frame_id)
        warn_rejections(self, self.loop.take_rejections())
        if not self.sync:
            return
        last = self.loop.last_ack
        if not taken and last is not None and stamp_ns <= last:
            # the plant published a step again (it lacked something): say it once more
            self._ack_pub.publish(Header(stamp=stamp(last)))
        self._poll()

    def _on_input(self, robot, msg) -> None:
        self.loop.on_input(robot, time_ns(msg.header.stamp), (msg.vector.x, msg.vector.y))
        if self.sync:
            self._poll()

    def _poll_before_start(self) -> None:
        if not self.loop.clock.started:
            self._poll()

    def _poll(self) -> None:
        if self.loop.finished and not self.sync:
            self._ticks.cancel()
            return
        for plan in self.loop.poll(self._now()):
            self._plan_pub.publish(plan_message(plan, self.fingerprint))
            self.published += 1
            p = plan.predicted
            self.get_logger().info(
                f"plan {plan.plan_id} from step {plan.first_step} (poses of step "
                f"{plan.pose_step}): predicted rho {p.get('robustness', float('nan')):.5f}, "
                f"C {p.get('cost', float('nan')):.4f}"
                + ("" if p.get("improved") else " (unchanged)")
                + f", {p.get('iterations', 0)} iterations",
                throttle_duration_sec=0.0 if self.sync else 1.0)
        if self.loop.finished and not self._cut_reported:
            self._cut_reported = True
            rp = self.loop.replanner
            late = self.loop.late_cycles
            if rp.cut or late:
                self.get_logger().warning(
                    f"{rp.cut} of {rp.cycles} cycles stopped before their budget of "
                    f"{self.loop.budget * 1e3:.0f} ms (replan_budget) with fewer iterations, "
                    f"{late} started too late for their scheduled step: the machine is slower "
                    f"than the cycle")
            else:
                self.get_logger().info(f"{rp.cycles} cycles, every one on its schedule and "
                                       f"within its budget of {self.loop.budget * 1e3:.0f} ms")
            if self.sync or plan.first_step == 0:
                # the plan must be with every controller before the step the plant goes on to
                self._plan_pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))
        if self.loop.initial is not None and not self.ready_sent:
            self._ready_pub.publish(Header(stamp=stamp(self._now()), frame_id=REPLANNER))
            self.ready_sent = True
            self.get_logger().info("the pre-start plan is out: ready")
        if self._ack_pub is not None:
            for t in self.loop.take_acks():
                self._ack_pub.publish(Header(stamp=stamp(t)))


def main(args=None) -> int:
    return spin_node("replanner", ReplannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

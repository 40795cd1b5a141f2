"""The online STL monitor: the robustness of a deployment, step by step, as a plain class.

The monitor samples the robots' task points once per step, ``x_0 .. x_T`` (``T + 1`` samples,
as a training rollout), into a trace of the scenario's shape ``(T+1, n)``. All robustness is
computed by ``stl`` on that trace, so once the trace is full the final robustness is
``Task.robustness`` of it, the number ``stl-pi2 evaluate`` and the training summary give for
the same trajectory, to the bit.

Per step ``t`` it reports, for every subtask ``i`` (``status``, shape ``(4, M)``; computed with
the numpy predicates, ``Conjunction.robustness``, equal to the compiled kernel up to rounding):

==========  =====================================================================================
row         meaning
==========  =====================================================================================
0           ``rho^psi_i(t)``: robustness of the subtask's non-temporal formula at ``x_t``
1           ``gamma_i(t)``: the funnel's lower edge (PPC keeps ``gamma_i < rho^psi_i < rho_max``)
2           ``rho_max,i``: the funnel's upper edge
3           ``rho^phi_i`` of the trace so far, held at ``x_t`` to the horizon: "if the robots
            stopped here"; at ``t = T`` the final robustness of subtask ``i``
==========  =====================================================================================

A step whose sample was missed (a late timer) takes the next sample (``held`` counts them);
a robot whose pose never came is NaN, and NaN robustness is not satisfied.

The cost needs the inputs ``u_t``. The deploy controllers send each step's input (the
``Command.input`` of ``controller``) beside their command, and ``MonitorCore`` computes the cost
from those: the cost of the commands sent (``cost_from = 'commands'``, the default). For
robots driven by controllers that do not send them, ``cost_from = 'motion'`` infers them from
the motion, ``u_t = (x_{t+1} - x_t)/dt - f(x_t)`` (``OnlineMonitor.inputs``): the input of an
Euler-integrated plant up to rounding, the realised disturbance included under noise.

How far the verdict can be trusted is part of it:

===================  ========================================================================
field                meaning
===================  ========================================================================
``held_samples``     samples for which some robot had no pose of that very step (an older pose
                     stands in)
``held_inputs``      (robot, step) inputs that never came; the robot's previous input stands in
                     (zero before its first), as a plant holds the last command
``rejected_poses``   poses the ``PoseFilter`` rejected, per reason
``exact``            lockstep (``sync``) and nothing held: the trace and the inputs are the
                     plant's, so ``robustness`` and ``cost`` are ``stl-pi2 evaluate``'s for them;
                     always false in real time
``replans``          with ``plan_stats`` (replanning): the plans the controllers applied (each
                     reports its ``PlanBook``'s at the horizon; the fewest of any), with
                     ``replans_per_robot`` and ``plan_stats_missing``
``plan_latency_ms``  ``{median, max}`` over every adoption of every controller: from the plan's
                     stamp (the time of the step its delay counts from) to the command that
                     used it
``plan_gap_max_ms``  the longest time between two plans taking effect at one controller (the
                     steps of consecutive adoptions after step 0, times ``dt``; the most of
                     any): ``1000 / plan_gap_max_ms`` is the replanning rate throughout, as the
                     robots see it; None with fewer than two such adoptions
===================  ========================================================================
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..scenario.loader import Scenario
from .pose_filter import PoseFilter, Rejection
from .sampler import SAMPLE_GRACE, PoseSampler
from .timing import StepClock

#: Where the verdict's cost takes its inputs from (see the module docstring).
COST_FROM = ("commands", "motion")


class OnlineMonitor:
    """See the module docstring.

    Parameters
    ----------
    scenario : Scenario
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.T = scenario.T
        self.x = np.full((self.T + 1, scenario.n), np.nan)
        #: samples recorded, ``0..T+1``; the trace is complete at ``T + 1``
        self.filled = 0
        #: steps that took a later sample because theirs was missed
        self.held = 0
        times = np.arange(self.T + 1) * scenario.dt
        self._gamma = np.stack([s.funnel.gamma(times) for s in scenario.subtasks], axis=-1)
        self._rho_max = np.array([s.funnel.rho_max for s in scenario.subtasks])
        self._r = np.full((self.T + 1, len(scenario.subtasks)), np.nan)
        self._r_filled = 0

    @property
    def done(self) -> bool:
        return self.filled == self.T + 1

    @property
    def step(self) -> int:
        """The step of the latest sample (-1 before the first)."""
        return self.filled - 1

    def record(self, k: int, x) -> bool:
        """The sample of step ``k``, ``x (n,)``; False if it is not new (``k`` already filled).

        Steps between the last sample and ``k`` get this sample too (counted in ``held``).
        Samples past ``T`` are ignored.
        """
        if k < self.filled or self.done:
            return False
        k = min(int(k), self.T)
        x = np.asarray(x, dtype=float)
        self.held += k - self.filled
        self.x[self.filled:k + 1] = x
        self.filled = k + 1
        return True

    def rho_psi(self) -> np.ndarray:
        """``rho^psi`` of every subtask at every sample so far, ``(filled, M)``."""
        self._update_rho_psi()
        return self._r[:self.filled].copy()

    def _update_rho_psi(self) -> None:
        # numpy per new sample (Conjunction.robustness): the compiled Task pass evaluates
        # whole traces of T + 1 samples, and the monitor adds one sample at a time
        new = slice(self._r_filled, self.filled)
        if new.start < new.stop:
            xs = self.x[new]
            self._r[new] = np.stack([s.formula.psi.robustness(xs)
                                     for s in self.scenario.subtasks], axis=-1)
            self._r_filled = self.filled

    def _held_rho_psi(self) -> np.ndarray:
        """``rho^psi`` of the trace held at its last sample to the horizon, ``(T+1, M)``.

        Per sample, so the held samples' rows are copies of the last row.
        """
        self._update_rho_psi()
        r = self._r.copy()
        if 0 < self.filled <= self.T:
            r[self.filled:] = r[self.filled - 1]
        return r

    def subtask_robustness(self) -> np.ndarray:
        """``rho^phi_i`` of the trace held at its last sample, ``(M,)`` (row 3 of ``status``)."""
        return self.scenario.task.subtask_robustness(rho_psi=self._held_rho_psi())

    def status(self) -> np.ndarray:
        """The ``(4, M)`` table of the module docstring at the latest step."""
        if self.filled == 0:
            raise RuntimeError("no sample yet")
        k = self.step
        r = self._held_rho_psi()
        sub = self.scenario.task.subtask_robustness(rho_psi=r)
        return np.stack([r[k], self._gamma[k], self._rho_max, sub])

    def inputs(self) -> np.ndarray:
        """The inputs inferred from the motion, ``(T, m)`` (see the module docstring)."""
        x = self.x
        F = self.scenario.model.F
        return (x[1:] - x[:-1]) / self.scenario.dt - x[:-1] @ F.T

    def verdict(self, run_dir: str = "", u: np.ndarray | None = None) -> dict:
        """The final result: ``cost``, ``robustness``, ``subtask_robustness``, ``satisfied``, ...

        ``robustness`` is ``Task.robustness`` of the trace; NaN (a robot never seen) is written
        as None, and is not satisfied. ``u`` (T, m): the inputs of the cost; None infers them
        from the motion (``inputs``).
        """
        if not self.done:
            raise RuntimeError(f"the trace has {self.filled} of {self.T + 1} samples")
        s = self.scenario
        rho_psi = s.task.psi_robustness(self.x)
        sub = s.task.subtask_robustness(rho_psi=rho_psi)
        rho = float(np.min(sub)) if not np.any(np.isnan(sub)) else math.nan
        cost = float(s.cost(self.x, self.inputs() if u is None else u, rho_psi=rho_psi))

        def num(v):
            return None if math.isnan(v) else v

        return {"run_dir": str(run_dir), "scenario": s.name, "cost": num(cost),
                "cost_name": s.cost_name, "robustness": num(rho),
                "subtask_robustness": [num(float(v)) for v in sub],
                "rho_min": s.rho_min, "satisfied": bool(rho >= s.rho_min),
                "steps": self.T, "held_samples": self.held}


class InputBook:
    """The inputs ``u_t`` the controllers sent, per robot and step, ``(T, m)``.

    ``record(i, k, u)`` stores robot ``i``'s input of step ``k`` (the first one; repeats and
    steps outside ``0..T-1`` are ignored). ``complete_before(k)``: every robot's inputs of
    steps ``0..k-1`` are in. ``held()`` fills the missing ones with the robot's previous input
    (zero before its first) and says how many it filled.
    """

    def __init__(self, scenario: Scenario):
        self.T, self.R = scenario.T, scenario.R
        self.u = np.zeros((self.T, scenario.m))
        self.have = np.zeros((self.T, self.R), dtype=bool)
        #: per robot, the first step whose input has not come (inputs 0..k-1 all in)
        self._prefix = np.zeros(self.R, dtype=int)

    def record(self, i: int, k: int, u) -> bool:
        if not (0 <= k < self.T) or self.have[k, i]:
            return False
        self.u[k, 2 * i:2 * i + 2] = u
        self.have[k, i] = True
        while self._prefix[i] < self.T and self.have[self._prefix[i], i]:
            self._prefix[i] += 1
        return True

    def complete_before(self, k: int) -> bool:
        return bool(np.all(self._prefix >= min(k, self.T)))

    def prefix(self) -> int:
        """The first step whose input some robot has not sent (every input before is in)."""
        return int(self._prefix.min())

    def held(self, upto: int | None = None) -> tuple[np.ndarray, int]:
        """``(u (K, m), count)``: the inputs of the steps ``0..K-1`` (``K = upto``, default
        ``T``) with the missing ones held (see the class), and how many were missing.
        """
        K = self.T if upto is None else max(0, min(int(upto), self.T))
        u = self.u[:K].copy()
        have = self.have[:K]
        for i in range(self.R):
            for k in np.flatnonzero(~have[:, i]):
                u[k, 2 * i:2 * i + 2] = u[k - 1, 2 * i:2 * i + 2] if k > 0 else 0.0
        return u, int(np.count_nonzero(~have))


class EarlyInputs:
    """Controller inputs that came before the start message, kept until it comes.

    ``/deploy/start`` and a controller's ``policy_input`` are different topics, and DDS does
    not order one reader's messages across topics: a controller that has the start may send
    its input of step 0 before the start reaches this node. Its step is known only from
    ``t_0``, so it is held (the newest ``limit``) and replayed once the start is in; dropped,
    the lockstep acknowledgement of step 1 would wait for it forever. Inputs of an earlier run
    are replayed too, and refused then as stamped before ``t_0``.
    """

    def __init__(self, limit: int):
        self._items: deque = deque(maxlen=int(limit))

    def hold(self, robot: str, stamp_ns: int, u) -> None:
        self._items.append((robot, int(stamp_ns), np.array(u, dtype=float)))

    def release(self) -> list[tuple[str, int, np.ndarray]]:
        """The inputs held, oldest first; the store is empty after."""
        out = list(self._items)
        self._items.clear()
        return out


class MonitorCore:
    """The monitor node without messages: poses and clock in, per-step status and verdict out.

    It samples every robot's task point (its pose, or the point ``look_ahead`` ahead of it)
    once per step, from the poses' stamps: the sample of step ``k`` takes, for each robot, its
    newest pose stamped in step ``k`` or before, and is taken once every robot has a pose
    stamped in step ``k`` or later (so a plant that stamps its poses with the step times is
    sampled exactly, whatever order the robots' topics arrive in: the monitor does not hold
    the lockstep back, so the poses of later steps of one robot may come before those of
    another). Without ``sync`` a step is also sampled once the node's clock has left it, so a
    robot whose poses stop does not stall the monitor; in lockstep (``sync``) only the poses
    count, since the plant's clock runs ahead of the poses the monitor has read.

    ``on_pose`` and ``on_tick`` return the ``(4, M)`` status of every step sampled by the
    event (a list, often empty); ``on_input`` takes a controller's input of a step;
    ``verdict`` is set once the trace is complete (in lockstep with ``cost_from =
    'commands'``: and every input is in). ``held`` counts the samples for which some robot had
    no pose of that very step (a slower pose stream, or a silent robot): they repeat an older
    pose.

    Every pose passes ``pose_filter`` first; a rejected one is counted and dropped.

    In lockstep the plant waits for the monitor (``barrier.CommandBarrier``): step ``k`` is
    **acknowledged** once its sample is taken and every input of the steps before it is in;
    ``take_acks`` hands out the stamps of the steps newly acknowledged, ``last_ack`` the
    latest.

    Parameters
    ----------
    scenario : Scenario
    topics : dict robot -> topic
    look_ahead : float
        ``l`` (m, >= 0); 0 for holonomic robots.
    sync : bool
    run_dir : str
        Written into the verdict.
    cost_from : {'commands', 'motion'}
        The inputs of the cost (module docstring).
    pose_filter : PoseFilter or None
        None: the defaults.
    sample_grace : float
        Real time: seconds past a step's end that its sample waits for a pose still missing
        before an older one stands in (``sampler.SAMPLE_GRACE``).
    """

    def __init__(self, scenario: Scenario, topics: dict[str, str], *, look_ahead: float = 0.0,
                 sync: bool = False, run_dir: str = "", cost_from: str = "commands",
                 pose_filter: PoseFilter | None = None, plan_stats: bool = False,
                 sample_grace: float = SAMPLE_GRACE):
        #: wait for every controller's plan statistics before the verdict (replanning)
        self.expect_plan_stats = bool(plan_stats)
        if not (look_ahead >= 0 and math.isfinite(look_ahead)):
            raise ValueError(f"look_ahead = {look_ahead!r}: expected a finite number >= 0")
        if cost_from not in COST_FROM:
            raise ValueError(f"cost_from = {cost_from!r}: expected one of {list(COST_FROM)}")
        self.cost_from = cost_from
        self.filter = pose_filter if pose_filter is not None else PoseFilter(
            scenario.robots, topics=topics)
        self._rejections: list[Rejection] = []
        self.scenario = scenario
        self.topics = dict(topics)
        self.look_ahead = float(look_ahead)
        self.sync = bool(sync)
        self.run_dir = str(run_dir)
        self.clock = StepClock(scenario.dt, scenario.T)
        self._early = EarlyInputs(8 * scenario.R)
        self._reset()
        # load (or compile) the verdict's kernels now: seen, 22 s at the horizon of a loaded
        # lockstep run, after the plant had finished
        still = np.tile(scenario.x0, (scenario.T + 1, 1))
        scenario.cost(still, np.zeros((scenario.T, scenario.m)),
                      rho_psi=scenario.task.psi_robustness(still))
        #: the poses and the rule that samples them (``sampler.PoseSampler``)
        self.sampler = PoseSampler(scenario.robots, self.clock, sync=self.sync,
                                   look_ahead=self.look_ahead, keep=4 * scenario.T + 16,
                                   grace=sample_grace)
        #: per robot, ``[(stamp_ns, task point)]`` in stamp order (also from before the start)
        self.history = self.sampler.history

    def _reset(self) -> None:
        self.trace = OnlineMonitor(self.scenario)
        self.inputs = InputBook(self.scenario)
        self.verdict: dict | None = None
        self.held = 0
        #: the latest step acknowledged (-1: none) and the stamps not yet handed out
        self.acked = -1
        self._acks: list[int] = []
        #: per robot, ``{replans, latencies_ms, adopted_steps}`` from its controller
        #: (``on_plan_stats``)
        self.plan_stats: dict[str, dict] = {}
        self._gave_up_plan_stats = False

    def on_start(self, t0_ns: int) -> bool:
        """A start message; a new start begins a new trace (with the inputs that came first)."""
        if not self.clock.start(t0_ns):
            return False
        self._reset()
        for robot, stamp_ns, u in self._early.release():
            self.on_input(robot, stamp_ns, u)
        return True

    def on_pose(self, robot: str, x: float, y: float, yaw: float, stamp_ns: int,
                now_ns: int, frame_id: str = "world") -> list:
        if robot not in self.history:
            return []
        rejected = self.filter.check(robot, x, y, yaw, stamp_ns, frame_id, now_ns)
        if rejected is not None:
            self._rejections.append(rejected)
            return []
        if not self.sampler.add(robot, x, y, yaw, stamp_ns, now_ns):
            return []                                   # out of order
        return self._sample(now_ns)

    def _step(self, stamp_ns: int) -> int:
        """The step of a stamp; -1 before ``t_0``."""
        return self.sampler.step_of(stamp_ns)

    def on_tick(self, now_ns: int) -> list:
        return self._sample(now_ns)

    def on_input(self, robot: str, stamp_ns: int, u) -> bool:
        """A controller's input ``u (2,)`` of the step its stamp names; False if not used
        (an unknown robot, a non-finite input, a repeat, a step outside ``0..T-1``; before the
        start it is held for the start: ``EarlyInputs``).
        """
        if robot not in self.history:
            return False
        if not self.clock.started:
            self._early.hold(robot, stamp_ns, u)
            return False
        u = np.asarray(u, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            return False
        k = self._step(int(stamp_ns))
        if not self.inputs.record(self.scenario.robot_index(robot), k, u):
            return False
        self._conclude()
        return True

    def take_rejections(self) -> list[Rejection]:
        """The poses rejected since the last call (the node warns for the ``first`` ones)."""
        out, self._rejections = self._rejections, []
        return out

    def on_plan_stats(self, robot: str, replans: int, latencies_ms,
                      adopted_steps=()) -> bool:
        """A controller's plan statistics at the horizon (``ControllerCore.plan_stats``)."""
        if robot not in self.history or not self.clock.started:
            return False
        self.plan_stats[robot] = {"replans": int(replans),
                                  "latencies_ms": [float(v) for v in latencies_ms],
                                  "adopted_steps": [int(k) for k in adopted_steps]}
        self._conclude()
        return True

    @property
    def waiting_for_plan_stats(self) -> bool:
        """The verdict waits for nothing but some controller's plan statistics."""
        return (self.verdict is None and self.trace.done and self.expect_plan_stats
                and not self._gave_up_plan_stats
                and len(self.plan_stats) < len(self.scenario.robots))

    def give_up_plan_stats(self) -> None:
        """Conclude without the plan statistics still missing (a controller that died)."""
        self._gave_up_plan_stats = True
        self._conclude()

    def take_acks(self) -> list[int]:
        """The stamps of the steps acknowledged since the last call (lockstep)."""
        out, self._acks = self._acks, []
        return out

    @property
    def last_ack(self) -> int | None:
        """The stamp of the latest step acknowledged, or None."""
        return None if self.acked < 0 else self.clock.stamp_ns(self.acked)

    def state_at(self, k: int) -> tuple[np.ndarray, bool]:
        """The sample of step ``k`` (``sampler.PoseSampler.state_at``)."""
        return self.sampler.state_at(k)

    def _sample(self, now_ns: int) -> list:
        out = []
        while self.clock.started and not self.trace.done:
            k = self.trace.filled
            if not self.sampler.ready(k, now_ns):
                break
            x, exact = self.sampler.take(k)
            self.held += not exact
            self.trace.record(k, x)
            out.append(self.trace.status())
        self._conclude()
        return out

    def _conclude(self) -> None:
        """Acknowledge the steps now complete; the verdict once everything it needs is in."""
        if not self.clock.started:
            return
        while self.acked + 1 < self.trace.filled and self.inputs.complete_before(self.acked + 1):
            self.acked += 1
            if self.sync:                           # nobody waits for them in real time
                self._acks.append(self.clock.stamp_ns(self.acked))
        if not self.trace.done or self.verdict is not None:
            return
        by_commands = self.cost_from == "commands"
        if by_commands and self.sync and not self.inputs.complete_before(self.scenario.T):
            return                                  # lockstep: the last inputs are on their way
        if self.waiting_for_plan_stats:
            return
        u, held_inputs = self.inputs.held() if by_commands else (None, 0)
        v = self.trace.verdict(self.run_dir, u=u)
        v["held_samples"] = self.held
        v["held_inputs"] = held_inputs
        v["cost_from"] = self.cost_from
        v["rejected_poses"] = self.filter.totals()
        v["exact"] = bool(self.sync and self.held == 0 and held_inputs == 0)
        if self.expect_plan_stats:
            v.update(self._plan_fields())
        self.verdict = v

    def _plan_fields(self) -> dict:
        """``replans`` (plans applied: the fewest of any controller; they agree unless one
        lost a plan), ``plan_latency_ms`` ``{median, max}`` over every adoption, per robot
        ``replans_per_robot``, ``plan_gap_max_ms`` and the robots whose statistics never came.
        """
        got = self.plan_stats
        lat = np.array([v for st in got.values() for v in st["latencies_ms"]])
        gaps = [np.diff([k for k in st["adopted_steps"] if k > 0]) for st in got.values()]
        gaps = np.concatenate(gaps) if gaps else np.zeros(0)
        return {"replans": min((st["replans"] for st in got.values()), default=None),
                "replans_per_robot": {r: st["replans"] for r, st in got.items()},
                "plan_latency_ms": {"median": float(np.median(lat)) if lat.size else None,
                                    "max": float(lat.max()) if lat.size else None},
                "plan_gap_max_ms": (float(gaps.max() * self.scenario.dt * 1e3)
                                    if gaps.size else None),
                "plan_stats_missing": [r for r in self.scenario.robots if r not in got]}

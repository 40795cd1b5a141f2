"""The replanner's side of a deployment: trace, schedule, plans, acknowledgements (no rclpy).

``ReplanLoop`` is everything the ``replanner`` node does except the messages, and the loop
``closed_loop`` runs in one process (``stl-pi2 evaluate --replan``): the same class, so the
node in lockstep and the one-process evaluation hand the same plans to the controllers. Per
event (a pose, a controller's input, a start, a poll, all with the clock as integer
nanoseconds) it

1. **assembles the observed trace**: the poses, after an optional ``PoseFilter``, sampled once
   per step (``sampler.PoseSampler``, the monitor's rule) into ``x_0, x_1, ...``, and the
   inputs ``u_t`` the controllers sent (``/<robot>/policy_input``) by the step their stamp
   names (``monitor.InputBook``);
2. **runs the pre-start cycle** once every robot's pose is in, before the start (the robots
   wait for it: the plant's ``StartGate`` waits for the replanner's ready, said once this plan
   is out): from the measured start ``x_0``, a plan from step 0 (``Replanner.replan(...,
   first_step=0)``). It is stamped 0: "the start"; its latency counts from ``t_0``
   (``ControllerCore.on_start``), as the one-process loop counts it;
3. **decides when a cycle is due** and runs it (``Replanner.replan``), every
   ``P = replan_period / dt`` steps, at ``k = P, 2P, ...``:

   * lockstep (``sync``): the cycle of step ``k`` runs once the sample of step ``k`` and every
     input of the steps before ``k`` are in, exactly; it plans from ``x_0..x_j``,
     ``j = max(k - d, 0)`` (``d`` the controllers' latency: the poses the controllers have at
     step ``k``) and ``u_0..u_{k-1}``;
   * real time: the cycle of step ``K`` runs once the clock reaches ``K``; it plans from
     the clock's step ``k >= K`` with the inputs ``u_0..u_{k-1}`` (one not in yet is held:
     the robot's previous input, as the monitor and a plant's watchdog hold it; counted in
     ``held_inputs``) and the samples ``x_0..x_j``, ``j = min(latest, max(k - d, 0))``.
     **The schedule holds**: a cycle that starts late (the process got the CPU late: ``k >
     K``, or late in step ``K``) still plans for the first step ``K + a``, with what is left
     of its budget, so that a new plan takes effect every ``P`` steps whatever the machine's
     load; the next cycle is ``K + P``. Only a cycle with nothing left of its budget (or
     ``k >= K + a``) gives ``K`` up: it plans for ``k + a`` with a whole budget, is counted in
     ``late_cycles``, and the next cycle is the next multiple of ``P`` after ``k`` (cycles
     never pile up);
4. **stamps** each plan with ``t_0 + (s - a) dt``, ``s`` its first step (``a = replan_delay
   / dt`` rounded up, at least 1, ``Replanner.delay``): the time of the step its delay counts
   from, ``k`` in lockstep, the scheduled ``K`` in real time (the plan latency ``PlanBook``
   measures counts from it, so a late start shows there). In real time a cycle stops
   iterating before its budget is spent (``replan_budget``, by default ``0.8 a dt``, counted
   from ``t_0 + K dt``; ``Replanner.replan``'s ``deadline``) and hands on the best plan so
   far, so that it is with the controllers by its first step (lockstep runs every iteration:
   virtual time);
5. in lockstep **acknowledges** step ``k`` (``take_acks``) once its sample and every input
   before it are in and, at a cycle's step, once that cycle's plan is out: the plant waits for
   it (``barrier.CommandBarrier``), so that the plan is with the controllers before the poses
   of its first step ``k + a > k`` exist.

The cycles end once a plan's first step would reach the horizon ``T``.
"""

from __future__ import annotations

import numpy as np

from .monitor import EarlyInputs, InputBook
from .pose_filter import PoseFilter, Rejection
from .replan import Plan, Replanner
from .sampler import SAMPLE_GRACE, PoseSampler
from .timing import StepClock

#: The stamp of the pre-start cycle's plan: "the start" (see the module docstring).
PRESTART_STAMP = 0


class ReplanLoop:
    """See the module docstring.

    Parameters
    ----------
    replanner : Replanner
        Its ``latency`` is the controllers' ``d``, its ``period`` and ``delay`` the schedule.
    sync : bool
        Lockstep (module docstring, 3 and 5).
    look_ahead : float
        ``l`` (m, >= 0): the task points are this far ahead of the poses (unicycles).
    pose_filter : PoseFilter or None
        The checks every pose passes (the node's); None: every pose is taken.
    sample_grace : float
        Real time: seconds past a step's end its sample waits for a late pose
        (``sampler.SAMPLE_GRACE``, the monitor's).
    """

    def __init__(self, replanner: Replanner, *, sync: bool, look_ahead: float = 0.0,
                 pose_filter: PoseFilter | None = None, sample_grace: float = SAMPLE_GRACE):
        s = replanner.scenario
        self.replanner = replanner
        self.scenario = s
        self.sync = bool(sync)
        #: real time: the seconds a cycle's iterations may take (``ReplanSettings.budget``)
        self.budget = replanner.settings.budget(s.dt)
        self.filter = pose_filter
        self._rejections: list[Rejection] = []
        self.clock = StepClock(s.dt, s.T)
        self._early = EarlyInputs(8 * s.R)
        self.sampler = PoseSampler(s.robots, self.clock, sync=self.sync, look_ahead=look_ahead,
                                   keep=4 * s.T + 16, grace=sample_grace)
        #: the pre-start cycle's plan once it ran
        self.initial: Plan | None = None
        #: every plan handed out, in order
        self.plans: list[Plan] = []
        self._reset()

    def _reset(self) -> None:
        s = self.scenario
        #: the observed trace: ``x[:filled]`` sampled
        self.x = np.full((s.T + 1, s.n), np.nan)
        self.filled = 0
        #: samples for which some robot had no pose of that step
        self.held = 0
        self.inputs = InputBook(s)
        #: real time: the most inputs a cycle found missing (held) before its step
        self.held_inputs = 0
        #: real time: cycles that started too late for their scheduled first step (module
        #: docstring, 3)
        self.late_cycles = 0
        #: the step of the next cycle (after the pre-start one)
        self.next_cycle = self.replanner.period
        #: no cycle left (the last plan's first step would reach the horizon)
        self.finished = False
        self.acked = -1
        self._acks: list[int] = []

    # ----- events ----------------------------------------------------------------------------
    def on_start(self, t0_ns: int) -> bool:
        """Take a start message; a new start begins a new trace (the plan in force stays).

        The inputs that came before it are taken then (``EarlyInputs``).
        """
        if not self.clock.start(t0_ns):
            return False
        self._reset()
        for robot, stamp_ns, u in self._early.release():
            self.on_input(robot, stamp_ns, u)
        return True

    def on_pose(self, robot: str, x: float, y: float, yaw: float, stamp_ns: int, now_ns: int,
                frame_id: str = "world") -> bool:
        """Take a pose (also before the start); False if rejected or dropped."""
        if robot not in self.sampler.history:
            return False
        if self.filter is not None:
            rejected = self.filter.check(robot, x, y, yaw, stamp_ns, frame_id, now_ns)
            if rejected is not None:
                self._rejections.append(rejected)
                return False
        return self.sampler.add(robot, x, y, yaw, stamp_ns, now_ns)

    def on_input(self, robot: str, stamp_ns: int, u) -> bool:
        """Take a controller's input ``u (2,)`` of the step its stamp names; False if unused.

        Before the start it is held for the start (``EarlyInputs``).
        """
        if robot not in self.sampler.history:
            return False
        if not self.clock.started:
            self._early.hold(robot, stamp_ns, u)
            return False
        u = np.asarray(u, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            return False
        k = self.sampler.step_of(int(stamp_ns))
        return self.inputs.record(self.scenario.robot_index(robot), k, u)

    def take_rejections(self) -> list[Rejection]:
        out, self._rejections = self._rejections, []
        return out

    def take_acks(self) -> list[int]:
        """Return the stamps of the lockstep steps acknowledged since the last call."""
        out, self._acks = self._acks, []
        return out

    @property
    def last_ack(self) -> int | None:
        return None if self.acked < 0 else self.clock.stamp_ns(self.acked)

    # ----- the work --------------------------------------------------------------------------
    def poll(self, now_ns: int) -> list[Plan]:
        """Sample what is in, run the cycles now due; the plans to hand on, in order."""
        out = []
        if self.initial is None:
            x0 = self.sampler.latest()
            if x0 is None:
                return out
            plan = self.replanner.replan(x0[None], np.zeros((0, self.scenario.m)), first_step=0)
            self.replanner.warm_up()                    # while the robots wait (Replanner's doc)
            plan.stamp_ns = PRESTART_STAMP
            self.initial = plan
            out.append(plan)
        if not self.clock.started:
            return out
        T = self.scenario.T
        while self.filled <= T and self.sampler.ready(self.filled, now_ns):
            x, exact = self.sampler.take(self.filled)
            self.held += not exact
            self.x[self.filled] = x
            self.filled += 1
        while not self.finished:
            due = self._due(now_ns)
            if due is None:
                break
            plan = self._cycle(*due, now_ns)
            if plan is not None:
                out.append(plan)
        if self.sync:
            while (self.acked + 1 < min(self.filled, T) and
                   self.inputs.complete_before(self.acked + 1) and
                   (self.finished or self.acked + 1 < self.next_cycle)):
                self.acked += 1
                self._acks.append(self.clock.stamp_ns(self.acked))
        self.plans += out
        return out

    def _due(self, now_ns: int) -> tuple[int, int] | None:
        """Return ``(k, K)``: the step a cycle plans from now and its scheduled step, or None.

        See the module docstring, 3; in real time ``_cycle`` sets the next cycle (it depends on
        whether this one keeps its schedule).
        """
        K = self.next_cycle
        if self.sync:
            if self.filled > K and self.inputs.complete_before(K):
                self.next_cycle = K + self.replanner.period
                return K, K
            return None
        step = self.clock.step_at(now_ns)
        if step is None or step < K or self.filled == 0:
            return None
        return min(step, self.scenario.T), K

    def _cycle(self, k: int, K: int, now_ns: int) -> Plan | None:
        rp = self.replanner
        j = min(self.filled - 1, max(k - rp.latency, 0))
        first, deadline = None, None                    # lockstep: k + a, every iteration
        if self.sync:
            u = self.inputs.u[:k]
        else:
            u, missing = self.inputs.held(k)
            self.held_inputs = max(self.held_inputs, missing)
            # an anytime cycle, cut before its budget (``replan_budget``) counted from the
            # scheduled step's time, so that a loaded machine gets a plan with fewer
            # iterations on time rather than a late one
            left = self.budget - (now_ns - self.clock.stamp_ns(K)) / 1e9
            if left > 0.0 and k < K + rp.delay:
                first, self.next_cycle = K + rp.delay, K + rp.period
            else:                                       # too late for K's first step
                self.late_cycles += 1
                left = self.budget
                self.next_cycle = (k // rp.period + 1) * rp.period
            deadline = rp.clock() + left
        plan = rp.replan(self.x[:j + 1], u, first_step=first, deadline=deadline)
        if plan is None:
            self.finished = True
            return None
        plan.stamp_ns = self.clock.stamp_ns(plan.first_step - rp.delay)
        if plan.first_step + rp.period >= self.scenario.T:
            self.finished = True                        # the next one would start at T or later
        return plan

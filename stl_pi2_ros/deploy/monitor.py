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

The cost needs the inputs ``u_t``, which the monitor does not see; it infers them from the
motion, ``u_t = (x_{t+1} - x_t)/dt - f(x_t)``: the input of an Euler-integrated plant, up to
rounding; under process noise the realised disturbance is part of it.
"""

from __future__ import annotations

import math

import numpy as np

from ..scenario.loader import Scenario
from .timing import StepClock
from .unicycle import look_ahead_point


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

    def verdict(self, run_dir: str = "") -> dict:
        """The final result: ``cost``, ``robustness``, ``subtask_robustness``, ``satisfied``, ...

        ``robustness`` is ``Task.robustness`` of the trace; NaN (a robot never seen) is written
        as None, and is not satisfied.
        """
        if not self.done:
            raise RuntimeError(f"the trace has {self.filled} of {self.T + 1} samples")
        s = self.scenario
        rho_psi = s.task.psi_robustness(self.x)
        sub = s.task.subtask_robustness(rho_psi=rho_psi)
        rho = float(np.min(sub)) if not np.any(np.isnan(sub)) else math.nan
        cost = float(s.cost(self.x, self.inputs(), rho_psi=rho_psi))

        def num(v):
            return None if math.isnan(v) else v

        return {"run_dir": str(run_dir), "scenario": s.name, "cost": num(cost),
                "cost_name": s.cost_name, "robustness": num(rho),
                "subtask_robustness": [num(float(v)) for v in sub],
                "rho_min": s.rho_min, "satisfied": bool(rho >= s.rho_min),
                "steps": self.T, "held_samples": self.held}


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
    event (a list, often empty); ``verdict`` is set once the trace is complete. ``held``
    counts the samples for which some robot had no pose of that very step (a slower pose
    stream, or a silent robot): they repeat an older pose.

    Parameters
    ----------
    scenario : Scenario
    topics : dict robot -> topic
    look_ahead : float
        ``l`` (m, >= 0); 0 for holonomic robots.
    sync : bool
    run_dir : str
        Written into the verdict.
    """

    def __init__(self, scenario: Scenario, topics: dict[str, str], *, look_ahead: float = 0.0,
                 sync: bool = False, run_dir: str = ""):
        if not (look_ahead >= 0 and math.isfinite(look_ahead)):
            raise ValueError(f"look_ahead = {look_ahead!r}: expected a finite number >= 0")
        self.scenario = scenario
        self.topics = dict(topics)
        self.look_ahead = float(look_ahead)
        self.sync = bool(sync)
        self.run_dir = str(run_dir)
        self.clock = StepClock(scenario.dt, scenario.T)
        self._reset()
        #: per robot, ``[(stamp_ns, task point)]`` in stamp order (also from before the start)
        self.history: dict[str, list] = {r: [] for r in self.scenario.robots}

    def _reset(self) -> None:
        self.trace = OnlineMonitor(self.scenario)
        self.verdict: dict | None = None
        self.held = 0

    def on_start(self, t0_ns: int) -> bool:
        """A start message; a new start begins a new trace."""
        if not self.clock.start(t0_ns):
            return False
        self._reset()
        return True

    def on_pose(self, robot: str, x: float, y: float, yaw: float, stamp_ns: int,
                now_ns: int) -> list:
        if robot not in self.history:
            return []
        t = int(stamp_ns) if stamp_ns else int(now_ns)
        hist = self.history[robot]
        if hist and t < hist[-1][0]:
            return []                                   # out of order
        hist.append((t, look_ahead_point(x, y, yaw, self.look_ahead)))
        if len(hist) > 4 * self.scenario.T + 16:        # not started for long: keep it bounded
            del hist[:len(hist) // 2]
        return self._sample(now_ns)

    def _step(self, stamp_ns: int) -> int:
        """The step of a stamp; -1 before ``t_0``."""
        return -1 if stamp_ns < self.clock.t0_ns else self.clock.step_of_stamp(stamp_ns)

    def on_tick(self, now_ns: int) -> list:
        return self._sample(now_ns)

    def state_at(self, k: int) -> tuple[np.ndarray, bool]:
        """The sample of step ``k``, ``(n,)``, and whether every robot had a pose of step ``k``.

        Per robot: its newest pose of step ``k`` or before, else its oldest pose, else NaN.
        """
        x = np.full(self.scenario.n, np.nan)
        exact = True
        for i, r in enumerate(self.scenario.robots):
            hist = self.history[r]
            before = [p for t, p in hist if self._step(t) <= k]
            if before:
                x[2 * i:2 * i + 2] = before[-1]
            elif hist:
                x[2 * i:2 * i + 2] = hist[0][1]
            exact = exact and any(self._step(t) == k for t, _ in hist)
        return x, exact

    def _ready(self, k: int, now_ns: int) -> bool:
        if all(h and self._step(h[-1][0]) >= k for h in self.history.values()):
            return True
        if self.sync:
            return False
        step = self.clock.step_at(now_ns)
        return step is not None and step > k

    def _sample(self, now_ns: int) -> list:
        out = []
        while self.clock.started and not self.trace.done:
            k = self.trace.filled
            if not self._ready(k, now_ns):
                break
            x, exact = self.state_at(k)
            self.held += not exact
            self.trace.record(k, x)
            for r, hist in self.history.items():    # keep the newest pose of step k or before
                keep = [i for i, (t, _) in enumerate(hist) if self._step(t) <= k]
                if keep:
                    del hist[:keep[-1]]
            out.append(self.trace.status())
        if self.trace.done and self.verdict is None:
            self.verdict = self.trace.verdict(self.run_dir)
            self.verdict["held_samples"] = self.held
        return out

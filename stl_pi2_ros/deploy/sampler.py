"""One sample of every robot's task point per step, from the poses' stamps (no rclpy).

The monitor (``monitor.MonitorCore``) and the replanner (``replan_loop.ReplanLoop``) both turn
the robots' pose streams into a trace ``x_0, x_1, ...`` of the scenario's shape, with the same
rule, here:

* every accepted pose of robot ``r`` is kept with its stamp (the time of receipt when the
  stamp is zero), in stamp order (an older one is dropped), also from before the start;
* the sample of step ``k`` takes, for each robot, its newest pose stamped in step ``k`` or
  before (else its oldest pose, else NaN), and is **ready** once every robot has a pose
  stamped in step ``k`` or later; so a plant that stamps its poses with the step times is
  sampled exactly, whatever order the robots' topics arrive in. Without ``sync`` a step is
  also ready once the clock is ``grace`` past its end (``SAMPLE_GRACE``: a robot whose poses
  stop does not stall the trace, and a pose that comes late is still taken); in lockstep
  (``sync``) only the poses count;
* a sample is **exact** when every robot had a pose of that very step (else an older pose
  stands in: the monitor's ``held_samples``).

Positions are task points: the pose, or the point ``look_ahead`` ahead of it (unicycles).
"""

from __future__ import annotations

import math

import numpy as np

from .timing import StepClock
from .unicycle import look_ahead_point


#: Real time: seconds past a step's end that its sample waits for a pose still missing before an
#: older one stands in (rounded up to whole steps). Taking the step as soon as the clock had
#: left it counted a pose that a loaded machine delivered a few ms after the step as missing:
#: the monitor's ``held_samples`` (docs/replanning.md, "Real time").
SAMPLE_GRACE = 0.05


class PoseSampler:
    """See the module docstring.

    Parameters
    ----------
    robots : sequence of str
        In the scenario's order (robot ``i`` fills columns ``2i, 2i + 1``).
    clock : StepClock
        The owner's clock (its start decides the steps of the stamps).
    sync : bool
        Lockstep: only the poses make a step ready.
    look_ahead : float
        ``l >= 0`` (m).
    keep : int
        Poses kept per robot before the start at most (older ones are dropped).
    grace : float
        Real time: seconds (>= 0) past a step's end before the clock makes it ready
        (``SAMPLE_GRACE``); rounded up to whole steps.
    """

    def __init__(self, robots, clock: StepClock, *, sync: bool, look_ahead: float = 0.0,
                 keep: int = 4096, grace: float = SAMPLE_GRACE):
        if not (grace >= 0 and math.isfinite(grace)):
            raise ValueError(f"grace = {grace!r}: expected a finite number of seconds >= 0")
        #: steps past a step's end before the clock makes it ready
        self.grace_steps = math.ceil(grace * 1e9 / clock.step_ns - 1e-9)
        self.robots = tuple(robots)
        self.clock = clock
        self.sync = bool(sync)
        self.look_ahead = float(look_ahead)
        self.keep = int(keep)
        #: per robot, ``[(stamp_ns, task point (2,))]`` in stamp order
        self.history: dict[str, list] = {r: [] for r in self.robots}

    def add(self, robot: str, x: float, y: float, yaw: float, stamp_ns: int,
            now_ns: int) -> bool:
        """Keep an accepted pose; False if dropped (an unknown robot, or older than the last)."""
        hist = self.history.get(robot)
        if hist is None:
            return False
        t = int(stamp_ns) if stamp_ns else int(now_ns)
        if hist and t < hist[-1][0]:
            return False                                # out of order
        hist.append((t, look_ahead_point(x, y, yaw, self.look_ahead)))
        if len(hist) > self.keep:                       # not started for long: keep it bounded
            del hist[:len(hist) // 2]
        return True

    def step_of(self, stamp_ns: int) -> int:
        """Return the step of a stamp; -1 before ``t_0``."""
        return -1 if stamp_ns < self.clock.t0_ns else self.clock.step_of_stamp(stamp_ns)

    def latest(self) -> np.ndarray | None:
        """Every robot's newest task point ``(n,)``, or None while a robot has none."""
        if not all(self.history.values()):
            return None
        return np.concatenate([self.history[r][-1][1] for r in self.robots])

    def ready(self, k: int, now_ns: int) -> bool:
        """Whether the sample of step ``k`` can be taken (module docstring)."""
        if not self.clock.started:
            return False
        if all(h and self.step_of(h[-1][0]) >= k for h in self.history.values()):
            return True
        if self.sync:
            return False
        step = self.clock.step_at(now_ns)
        return step is not None and step > k + self.grace_steps

    def state_at(self, k: int) -> tuple[np.ndarray, bool]:
        """Return the sample of step ``k``, ``(n,)``, and whether every robot had a pose of it.

        Per robot: its newest pose of step ``k`` or before, else its oldest pose, else NaN.
        """
        x = np.full(2 * len(self.robots), np.nan)
        exact = True
        for i, r in enumerate(self.robots):
            hist = self.history[r]
            before = [p for t, p in hist if self.step_of(t) <= k]
            if before:
                x[2 * i:2 * i + 2] = before[-1]
            elif hist:
                x[2 * i:2 * i + 2] = hist[0][1]
            exact = exact and any(self.step_of(t) == k for t, _ in hist)
        return x, exact

    def take(self, k: int) -> tuple[np.ndarray, bool]:
        """Return ``state_at(k)``; forget the poses older than the newest of step ``k`` or before.

        The samples go forward only.
        """
        out = self.state_at(k)
        for hist in self.history.values():
            keep = [i for i, (t, _) in enumerate(hist) if self.step_of(t) <= k]
            if keep:
                del hist[:keep[-1]]
        return out

"""Time in deployment: the shared start, the policy step, and stale poses (no rclpy).

All times are integer nanoseconds on the node's clock (sim time or wall time), injected by the
caller, so the logic is tested without ROS and without sleeping.

Step ``k`` of the policy covers ``[t_0 + k dt, t_0 + (k + 1) dt)``, ``t_0`` the start shared by
every robot (the ``/deploy/start`` message). The policy has steps ``0..T-1``; from step ``T``
(``t_0 + T dt``, the horizon) on, the command is zero. The command of step ``k`` is stamped
``t_0 + k dt`` (``StepClock.stamp_ns``), which lets a lockstep plant match it to its step.

Symbols
-------
==========  ==============  ==================================================================
text        code            meaning
==========  ==============  ==================================================================
``t_0``     ``t0_ns``       start of the policy (ns on the node's clock)
``dt``      ``step_ns``     step length, ``round(dt * 1e9)`` ns
``k``       ``k``           policy step; ``0 <= k < T`` drives, ``k >= T`` is the zero command
``tau``     ``timeout_ns``  a pose older than this is stale
==========  ==============  ==================================================================
"""

from __future__ import annotations

from dataclasses import dataclass


def seconds_to_ns(seconds: float) -> int:
    """Integer nanoseconds of a duration or time in seconds (rounded)."""
    return int(round(seconds * 1e9))


class StepClock:
    """Which policy step is due, from the shared start time (see the module docstring).

    Parameters
    ----------
    dt : float
        Seconds per step.
    T : int
        Policy steps.
    """

    def __init__(self, dt: float, T: int):
        self.step_ns = seconds_to_ns(dt)
        if self.step_ns <= 0:
            raise ValueError(f"dt = {dt!r} s is not a positive number of nanoseconds")
        self.T = int(T)
        self.t0_ns: int | None = None
        #: the last step handed out by ``next_due`` (-1: none since the start)
        self.last = -1

    @property
    def started(self) -> bool:
        return self.t0_ns is not None

    def start(self, t0_ns: int) -> bool:
        """Set the start ``t_0``; True if it is new (a repeat of the same start is ignored).

        A different start restarts the policy from step 0 (a new deployment).
        """
        t0_ns = int(t0_ns)
        if t0_ns == self.t0_ns:
            return False
        self.t0_ns = t0_ns
        self.last = -1
        return True

    def stamp_ns(self, k: int) -> int:
        """``t_0 + k dt``: the time of step ``k``, the stamp of its command."""
        if self.t0_ns is None:
            raise RuntimeError("not started")
        return self.t0_ns + k * self.step_ns

    def step_at(self, now_ns: int) -> int | None:
        """The step whose interval holds ``now``, ``floor((now - t_0) / dt)``; None before t_0."""
        if self.t0_ns is None or now_ns < self.t0_ns:
            return None
        return (int(now_ns) - self.t0_ns) // self.step_ns

    def step_of_stamp(self, stamp_ns: int) -> int | None:
        """The step a message stamped ``stamp_ns`` belongs to (as ``step_at``)."""
        return self.step_at(stamp_ns)

    def next_due(self, k: int | None) -> int | None:
        """``k`` if it is later than the last step handed out (and records it), else None.

        Steps skipped by a late timer are not handed out afterwards: the policy is a function
        of time, so a late robot goes on with the current step.
        """
        if k is None or k <= self.last:
            return None
        self.last = k
        return k

    def drives(self, k: int) -> bool:
        """Whether step ``k`` has a policy command (``0 <= k < T``); else the command is zero."""
        return 0 <= k < self.T


@dataclass
class Pose:
    """The newest pose of one robot: position (m), heading (rad), stamp (ns)."""

    x: float
    y: float
    yaw: float
    stamp_ns: int


class PoseBook:
    """The newest pose of each robot and whether it is fresh enough to drive on.

    A pose's age is ``now - stamp`` on the node's clock, with the message's header stamp, or
    the time of receipt when the stamp is zero (a driver that does not stamp). A pose is stale
    when its age exceeds ``timeout_s``, or when none has come yet; a stamp in the future
    (another machine's clock running ahead) counts as age 0. A message older than the pose
    already held is ignored (out of order).

    Parameters
    ----------
    robots : sequence of str
        Names used in messages.
    topics : dict str -> str
        The topic each robot's pose comes from (named in warnings).
    timeout_s : float
        Seconds (> 0).
    """

    def __init__(self, robots, topics: dict[str, str], timeout_s: float):
        self.robots = tuple(robots)
        self.topics = dict(topics)
        self.timeout_ns = 0
        self.set_timeout(timeout_s)
        self.poses: dict[str, Pose] = {}
        #: messages ignored as out of order, per robot
        self.out_of_order = {r: 0 for r in self.robots}

    def set_timeout(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"pose timeout {timeout_s!r} s must be > 0")
        self.timeout_ns = seconds_to_ns(timeout_s)

    def update(self, robot: str, x: float, y: float, yaw: float, stamp_ns: int,
               now_ns: int) -> bool:
        """Store a pose; False if it is older than the one held (ignored)."""
        stamp_ns = int(stamp_ns) if stamp_ns else int(now_ns)
        held = self.poses.get(robot)
        if held is not None and stamp_ns < held.stamp_ns:
            self.out_of_order[robot] += 1
            return False
        self.poses[robot] = Pose(float(x), float(y), float(yaw), stamp_ns)
        return True

    def age_ns(self, robot: str, now_ns: int) -> int | None:
        """Age of the newest pose of ``robot`` (>= 0), or None if none came yet."""
        p = self.poses.get(robot)
        return None if p is None else max(0, int(now_ns) - p.stamp_ns)

    def stale(self, robots, now_ns: int) -> list[str]:
        """Those of ``robots`` whose pose is missing or older than the timeout, in order."""
        out = []
        for r in robots:
            age = self.age_ns(r, now_ns)
            if age is None or age > self.timeout_ns:
                out.append(r)
        return out

    def describe(self, robot: str, now_ns: int) -> str:
        """``robot1 on /robot1/pose: no pose yet`` or ``... last pose 0.52 s old``."""
        age = self.age_ns(robot, now_ns)
        what = "no pose yet" if age is None else f"last pose {age / 1e9:.3g} s old"
        return (f"{robot} on {self.topics.get(robot, '?')}: {what} (timeout "
                f"{self.timeout_ns / 1e9:.3g} s)")


def step_of_poses(clock: StepClock, book: PoseBook, robots) -> int | None:
    """The latest step for which every one of ``robots`` has a pose stamped in it or later.

    A lockstep plant stamps the poses of step ``k`` with ``t_0 + k dt``; a node that waits for
    this step uses the poses of step ``k`` whatever order they and the clock arrive in. None
    before the start or while a pose is missing.
    """
    if not clock.started:
        return None
    steps = []
    for r in robots:
        p = book.poses.get(r)
        k = None if p is None else clock.step_of_stamp(p.stamp_ns)
        if k is None:
            return None
        steps.append(k)
    return min(steps)


class StaleWatch:
    """Turns the stale set of each step into warnings on change (not at every step).

    ``observe(stale)`` returns ``(newly_stale, fresh_again)``, both lists of robot names.
    """

    def __init__(self):
        self.stale: tuple[str, ...] = ()

    def observe(self, stale) -> tuple[list[str], list[str]]:
        stale = tuple(stale)
        new = [r for r in stale if r not in self.stale]
        back = [r for r in self.stale if r not in stale]
        self.stale = stale
        return new, back

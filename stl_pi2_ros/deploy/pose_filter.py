"""Bad poses must not move a robot: the checks every pose passes before it is used (no rclpy).

The deploy controller and the monitor pass every pose message through one ``PoseFilter``
before it reaches their ``PoseBook`` or trace. A pose is rejected, and counted by reason, if

==============  ===============================================================================
reason          rule
==============  ===============================================================================
``non_finite``  ``x``, ``y`` or the heading is NaN or infinite
``frame``       its ``frame_id`` is not the scenario's world frame (``world_frame``)
``future``      its stamp ``t`` lies ahead of the node's clock by more than ``future_tolerance``:
                ``t - now > tau_f``
``jump``        it lies farther from the last accepted pose of the robot than the robot can
                move: ``||p - p_a|| > v_max max(t - t_a, 0) + delta``
==============  ===============================================================================

checked in that order (the first rule broken is the reason). ``p_a, t_a`` are the position and
stamp of the robot's last *accepted* pose, so a rejected pose never moves the reference, and it
never reaches the ``PoseBook``: it does not reset the stale-pose timer. A pose without a stamp
(0) is taken at its time of receipt, as ``PoseBook`` does. The first pose of a robot has no
reference and passes the jump rule.

Each reason warns once per robot (``Rejection.first``); the counts keep growing.

Symbols
-------
==============  ====================  =========================================================
text            code                  meaning
==============  ====================  =========================================================
``v_max``       ``max_linear``        fastest speed of a robot (m/s)
``delta``       ``jump_tolerance``    a jump allowed on top (m): noise, a localiser's update
``tau_f``       ``future_tolerance``  how far a stamp may lead the clock (s): clock offsets
``p_a, t_a``    ``_last``             last accepted position (m) and stamp (ns) of the robot
==============  ====================  =========================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .timing import seconds_to_ns

#: Reasons, in the order the rules are checked.
REASONS = ("non_finite", "frame", "future", "jump")
#: The world frame of every scenario unless a node is told otherwise.
WORLD_FRAME = "world"

_WHAT = {"non_finite": "a non-finite position or heading",
         "frame": "frame_id {frame!r}, not the world frame {world!r}",
         "future": "a stamp {lead:.3g} s ahead of the clock (tolerance {tol:.3g} s)",
         "jump": "a jump of {dist:.3g} m in {dt:.3g} s (at most {allowed:.3g} m: max_linear "
                 "{v:.3g} m/s and jump_tolerance {delta:.3g} m)"}


@dataclass(frozen=True)
class Rejection:
    """Why a pose was rejected: ``reason`` (one of ``REASONS``), whether it is the ``first``
    of this reason for this robot (the node warns then), and a ``message`` naming both.
    """

    robot: str
    reason: str
    first: bool
    message: str


class PoseFilter:
    """See the module docstring.

    Parameters
    ----------
    robots : sequence of str
    world_frame : str
        The only ``frame_id`` accepted.
    max_linear : float
        ``v_max`` (m/s, > 0).
    jump_tolerance : float
        ``delta`` (m, >= 0).
    future_tolerance : float
        ``tau_f`` (s, >= 0).
    topics : dict robot -> topic, optional
        Named in the messages.
    """

    def __init__(self, robots, *, world_frame: str = WORLD_FRAME, max_linear: float = 1.0,
                 jump_tolerance: float = 0.1, future_tolerance: float = 0.5, topics=None):
        if not (isinstance(world_frame, str) and world_frame):
            raise ValueError(f"world_frame = {world_frame!r}: expected a frame name")
        for name, v, lo in (("max_linear", max_linear, "> 0"),
                            ("jump_tolerance", jump_tolerance, ">= 0"),
                            ("future_tolerance", future_tolerance, ">= 0")):
            ok = isinstance(v, (int, float)) and math.isfinite(v) and (
                v > 0 if lo == "> 0" else v >= 0)
            if not ok:
                raise ValueError(f"{name} = {v!r}: expected a finite number {lo}")
        self.robots = tuple(robots)
        self.world_frame = world_frame
        self.max_linear = float(max_linear)
        self.jump_tolerance = float(jump_tolerance)
        self.future_ns = seconds_to_ns(future_tolerance)
        self.topics = dict(topics or {})
        #: rejected poses per robot and reason
        self.counts = {r: {k: 0 for k in REASONS} for r in self.robots}
        #: poses accepted per robot
        self.accepted = {r: 0 for r in self.robots}
        self._last: dict[str, tuple[float, float, int]] = {}

    def totals(self) -> dict[str, int]:
        """Rejected poses per reason, over all robots."""
        return {k: sum(c[k] for c in self.counts.values()) for k in REASONS}

    def reset_reference(self) -> None:
        """Forget the last accepted poses (a new deployment); the counts stay."""
        self._last.clear()

    def check(self, robot: str, x: float, y: float, yaw: float, stamp_ns: int,
              frame_id: str, now_ns: int) -> Rejection | None:
        """None if the pose may be used (it becomes the robot's reference), else why not.

        A robot that is not one of ``robots`` is passed through unchecked (the callers ignore
        it anyway).
        """
        if robot not in self.counts:
            return None
        t = int(stamp_ns) if stamp_ns else int(now_ns)
        info = {}
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            reason = "non_finite"
        elif frame_id != self.world_frame:
            reason, info = "frame", {"frame": frame_id, "world": self.world_frame}
        elif t - int(now_ns) > self.future_ns:
            reason, info = "future", {"lead": (t - now_ns) / 1e9, "tol": self.future_ns / 1e9}
        else:
            reason = self._jump(robot, x, y, t, info)
        if reason is None:
            last = self._last.get(robot)
            if last is None or t >= last[2]:
                self._last[robot] = (float(x), float(y), t)
            self.accepted[robot] += 1
            return None
        self.counts[robot][reason] += 1
        first = self.counts[robot][reason] == 1
        topic = self.topics.get(robot)
        where = f"{robot}" + (f" on {topic}" if topic else "")
        info.update(v=self.max_linear, delta=self.jump_tolerance)
        return Rejection(robot, reason, first,
                         f"rejecting poses of {where}: {_WHAT[reason].format(**info)} "
                         f"(warned once; counted by reason)")

    def _jump(self, robot, x, y, t, info) -> str | None:
        last = self._last.get(robot)
        if last is None:
            return None
        dt = max(t - last[2], 0) / 1e9
        dist = math.hypot(x - last[0], y - last[1])
        allowed = self.max_linear * dt + self.jump_tolerance
        if dist > allowed:
            info.update(dist=dist, dt=dt, allowed=allowed)
            return "jump"
        return None

"""The plant's two waits: for everyone to be ready, and for every step's answers (no rclpy).

``StartGate``: the plant starts (publishes ``/deploy/start``, or steps at all) only once every
participant has said it is ready: one deploy controller per robot, named by its robot, and the
monitor, named ``monitor``. A participant says so once it hears every topic it needs (its
subscriptions matched, and in lockstep the plant's ``/clock``); before that the poses of step 0
would reach no one, and a lockstep plant could run its whole horizon before a late node starts
(seen: 200 navigation steps in 0.12 s, the monitor holding 190 of them).

``CommandBarrier``: the lockstep. The plant advances step ``k`` only when every robot's command
stamped with the time of step ``k`` is in, and every acknowledging participant (the monitor;
with replanning also the replanner, ``replanner``, which acknowledges a step once its cycle's
plan is out) has acknowledged step ``k``: the monitor acknowledges step ``k`` once it has
sampled the poses of step ``k`` and holds every controller's input of the steps before. So no
pose sample is
ever overwritten in a queue before the monitor reads it, however loaded the CPU is: the poses
of step ``k + 1`` are published only after the monitor has read those of step ``k``.
"""

from __future__ import annotations

# the participant name of the replanner in both waits (``deploy.replan_loop``)
from .names import REPLANNER  # noqa: F401 (re-exported: the name lives in deploy/names.py)

#: The participant name of the monitor in both waits.
MONITOR = "monitor"


class StartGate:
    """Who has said it is ready; ``open`` once all ``participants`` have.

    ``ready(name)`` returns True the first time ``name`` says so, False for a repeat or a
    name that is not a participant (counted in ``unknown``).
    """

    def __init__(self, participants):
        self.participants = tuple(participants)
        if len(set(self.participants)) != len(self.participants):
            raise ValueError(f"participants {list(self.participants)} repeat a name")
        self._ready: set[str] = set()
        self.unknown = 0

    def ready(self, name: str) -> bool:
        if name not in self.participants:
            self.unknown += 1
            return False
        if name in self._ready:
            return False
        self._ready.add(name)
        return True

    @property
    def missing(self) -> list[str]:
        return [p for p in self.participants if p not in self._ready]

    @property
    def open(self) -> bool:
        return not self.missing


class CommandBarrier:
    """The lockstep: one command per robot, and one acknowledgement per ``acks`` participant,
    stamped with the time of the awaited step.

    ``offer(name, stamp_ns, command)`` (``command`` None for an acknowledgement) returns
    ``'accepted'``, ``'complete'`` (the last missing one), or why it was dropped: ``'stale'``
    (an earlier step), ``'early'`` (a later step), ``'duplicate'``, ``'unknown'`` (neither a
    robot of the scenario nor an acknowledging participant).
    """

    def __init__(self, robots, acks=()):
        self.robots = tuple(robots)
        self.acks = tuple(acks)
        self.stamp_ns: int | None = None
        self.commands: dict[str, tuple] = {}
        self._acked: set[str] = set()
        self.counts = {k: 0 for k in ("stale", "early", "duplicate", "unknown")}

    def expect(self, stamp_ns: int) -> None:
        self.stamp_ns = int(stamp_ns)
        self.commands = {}
        self._acked = set()

    @property
    def missing(self) -> list[str]:
        return ([r for r in self.robots if r not in self.commands]
                + [a for a in self.acks if a not in self._acked])

    def offer(self, name: str, stamp_ns: int, command=None) -> str:
        is_ack = name in self.acks
        if name not in self.robots and not is_ack:
            verdict = "unknown"
        elif self.stamp_ns is None or stamp_ns < self.stamp_ns:
            verdict = "stale"
        elif stamp_ns > self.stamp_ns:
            verdict = "early"
        elif name in (self._acked if is_ack else self.commands):
            verdict = "duplicate"
        else:
            if is_ack:
                self._acked.add(name)
            else:
                self.commands[name] = tuple(command)
            return "complete" if not self.missing else "accepted"
        self.counts[verdict] += 1
        return verdict

    def drop(self, name: str) -> bool:
        """Stop waiting for the acknowledging participant ``name`` (it has gone: a replanner
        that died); True if the awaited step is complete without it.
        """
        if name not in self.acks:
            return False
        self.acks = tuple(a for a in self.acks if a != name)
        self._acked.discard(name)
        return self.stamp_ns is not None and not self.missing

    def ordered(self) -> list[tuple]:
        """The commands in robot order (once complete)."""
        return [self.commands[r] for r in self.robots]

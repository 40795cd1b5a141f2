"""The rules of the lockstep, as plain Python (no rclpy), tested without ROS.

``StepBarrier`` (a simulator's wait for every robot's command), ``ControllerState`` (a
controller's feedforward and pending state), ``Watchdog`` (a timeout on an injected clock) and
``BatchBook`` (the learner's retry count and the identity it expects). The messages they judge
are the headers of ``protocol``.
"""

from __future__ import annotations

import math
import time
from typing import Callable, NamedTuple, Sequence

import numpy as np

from .protocol import DROP_REASONS, Command, State, Trajectory

# ----- the simulator's barrier ---------------------------------------------------------------


class StepBarrier:
    """Collects one command per robot for the step the simulator waits for.

    The expected identity is ``(run, batch, epoch, step)``. A command ``offer``-ed for robot
    ``r`` is

    * ``'foreign'``: another run (or none is known yet);
    * ``'stale'``: same run but an earlier ``(batch, epoch, step)``, or nothing is running;
    * ``'unexpected'``: a later ``(batch, epoch, step)`` (nobody has seen that state yet);
    * ``'duplicate'``: robot ``r`` has already answered this step;
    * ``'malformed'``: the payload is not ``(B, 2)`` or the message names another robot;
    * ``'accepted'``, or ``'complete'`` when it was the last one missing.

    Only accepted commands are written into ``u``; all others are counted in ``counts``.

    Parameters
    ----------
    robots : sequence of str
        Robot names in state order (robot ``r`` owns columns ``2r, 2r+1``).
    """

    def __init__(self, robots: Sequence[str]):
        self.robots = tuple(robots)
        self.R = len(self.robots)
        self.counts = dict.fromkeys(DROP_REASONS, 0)
        self.active = False
        self.run: int | None = None
        self.batch = self.epoch = self.step = 0
        self.u = np.empty((0, 2 * self.R))
        self._have = [False] * self.R
        self._n_have = 0

    def start(self, run: int, batch: int, epoch: int, B: int) -> None:
        """Expect the commands of step 0 of a new batch of ``B`` rollouts."""
        self.run, self.batch, self.epoch, self.step = int(run), int(batch), int(epoch), 0
        if self.u.shape[0] != B:
            self.u = np.empty((B, 2 * self.R))
        self._clear()
        self.active = True

    def stop(self) -> None:
        """Nothing is expected any more (the batch finished or was aborted)."""
        self.active = False

    def advance(self) -> None:
        """Expect the commands of the next step."""
        self.step += 1
        self._clear()

    def _clear(self) -> None:
        self._have = [False] * self.R
        self._n_have = 0

    @property
    def missing(self) -> tuple[str, ...]:
        """Names of the robots whose command for the current step has not arrived."""
        return tuple(name for name, h in zip(self.robots, self._have) if not h)

    def classify(self, r: int, header: Command) -> str | None:
        """The drop reason of a command for robot ``r`` with ``header``, or None to accept."""
        if self.run is None or header.run != self.run:
            return "foreign"
        if not self.active:
            return "stale"
        got = (header.batch, header.epoch, header.step)
        want = (self.batch, self.epoch, self.step)
        if got == want:
            return "duplicate" if self._have[r] else None
        if got < want:
            return "stale"
        return "unexpected"

    def offer(self, r: int, header: Command, u_r: np.ndarray) -> str:
        """Offer robot ``r``'s command ``u_r (B, 2)``; returns the verdict (class docstring)."""
        if not 0 <= r < self.R:
            raise IndexError(f"robot index {r} outside 0..{self.R - 1}")
        verdict = self.classify(r, header)
        if verdict is None and (u_r.shape != (self.u.shape[0], 2) or header.robot != r):
            verdict = "malformed"
        if verdict is not None:
            self.counts[verdict] += 1
            return verdict
        self.u[:, 2 * r:2 * r + 2] = u_r
        self._have[r] = True
        self._n_have += 1
        return "complete" if self._n_have == self.R else "accepted"

    def assemble(self) -> np.ndarray:
        """The complete input ``u_t (B, n)``, robots in order (a copy)."""
        if self._n_have != self.R:
            raise RuntimeError(f"step {self.step} is missing {list(self.missing)}")
        return self.u.copy()


# ----- a controller's state ------------------------------------------------------------------
class _Pending(NamedTuple):
    header: State
    x: np.ndarray


class ControllerState:
    """What a controller knows: the feedforward of one ``(run, batch)`` and pending states.

    A state ``(run, batch, epoch, step)`` is answered once, and only with the feedforward of
    its ``(run, batch)``. ``offer_state`` returns

    * ``'ready'``: answer it now (it is marked answered);
    * ``'pending'``: its feedforward has not arrived (a new batch, or a new run); it is kept
      (one at a time) and returned by the ``set_feedforward`` that matches it;
    * ``'duplicate'``: this very state was answered already;
    * ``'stale'``: an earlier batch, or an earlier ``(epoch, step)`` than the last answered;
    * ``'malformed'``: a step outside ``0..T-1`` or a batch size that differs from the
      feedforward's.

    A pending state is dropped as ``'foreign'`` when a state or feedforward of the live run
    shows it came from another run, and as ``'stale'`` when a newer one replaces it.

    Parameters
    ----------
    T : int
        Steps per rollout.
    """

    def __init__(self, T: int):
        self.T = int(T)
        self.counts = dict.fromkeys(DROP_REASONS, 0)
        self.ff_key: tuple[int, int] | None = None
        self.ff_size = 0
        self.law = 0
        self.gain = 1.0
        self.feedforward = None
        self.answered: tuple[int, int, int, int] | None = None
        self.pending: _Pending | None = None

    def _drop(self, reason: str) -> str:
        self.counts[reason] += 1
        return reason

    def _discard_pending(self, live_run: int) -> None:
        if self.pending is not None:
            self._drop("stale" if self.pending.header.run == live_run else "foreign")
            self.pending = None

    def set_feedforward(self, header, feedforward, size: int) -> _Pending | None:
        """Hold the feedforward of ``(header.run, header.batch)`` for ``size`` rollouts.

        ``header`` is a ``Feedforward`` or a ``RobotUpdate`` (both have ``run``, ``batch``,
        ``law_code`` and ``gain``); ``feedforward`` is kept as given (the node decides its
        layout). Returns the pending state that can be answered
        now (marked answered), or None. An older batch of the same run is ignored (stale), batch
        1 included: a late or replayed message must not move the robot back. A learner
        restarted with the same fixed ``run_id`` is told apart by its announcement
        (``RunSessions``), and ``restart_run`` forgets the run.
        """
        if (self.ff_key is not None and header.run == self.ff_key[0]
                and header.batch < self.ff_key[1]):
            self._drop("stale")
            return None
        self.ff_key = (header.run, header.batch)
        self.ff_size = int(size)
        self.law = int(header.law_code)
        self.gain = float(header.gain)
        self.feedforward = feedforward
        p = self.pending
        if p is None:
            return None
        if p.header.run == header.run and p.header.batch == header.batch:
            self.pending = None
            if p.x.shape[0] != self.ff_size:
                self._drop("malformed")
                return None
            self._mark(p.header)
            return p
        if p.header.run != header.run or p.header.batch < header.batch:
            self._discard_pending(header.run)
        return None

    def restart_run(self, run: int) -> None:
        """Forget what is held of run ``run``: its learner started again (with that run id)."""
        if self.ff_key is not None and self.ff_key[0] == run:
            self.ff_key, self.feedforward, self.answered = None, None, None
        if self.pending is not None and self.pending.header.run == run:
            self.pending = None

    def _mark(self, h: State) -> None:
        self.answered = (h.run, h.batch, h.epoch, h.step)

    def offer_state(self, header: State, x: np.ndarray) -> str:
        """Decide about the state ``x (B, n)`` with ``header``; see the class docstring.

        A ``'pending'`` state is copied, so ``x`` may be a view of the message.
        """
        h = header
        if not 0 <= h.step < self.T or x.ndim != 2:
            return self._drop("malformed")
        ff = self.ff_key
        if ff is None or h.run != ff[0] or h.batch > ff[1]:
            p = self.pending
            if p is not None:
                if (p.header.run == h.run and p.header.batch == h.batch
                        and (p.header.epoch, p.header.step) >= (h.epoch, h.step)):
                    return self._drop("stale")      # an older copy of the one we hold
                self._discard_pending(h.run)
            self.pending = _Pending(h, np.array(x))
            return "pending"
        if h.batch < ff[1]:
            return self._drop("stale")
        a = self.answered
        if a is not None and a[:2] == (h.run, h.batch):
            key, done = (h.epoch, h.step), a[2:]
            if key == done:
                return self._drop("duplicate")
            if key < done:
                return self._drop("stale")
        if x.shape[0] != self.ff_size:
            return self._drop("malformed")
        if self.pending is not None and self.pending.header.run != h.run:
            self._discard_pending(h.run)     # the live run answers: the pending one is foreign
        self._mark(h)
        return "ready"


class RunSessions:
    """Tells a learner restarted with the same run id from a replay of its old messages.

    The learner's announcement on ``/learner/run`` carries a ``session``, new for every start
    of a learner process. ``seen`` returns True when a run already known comes with another
    session: that run was started again, and what a node holds of it is stale. Anything else
    (no session, a non-integer one, the known session again: a replay) returns False.
    """

    def __init__(self):
        self.sessions: dict[int, int] = {}

    def seen(self, announcement) -> bool:
        if not isinstance(announcement, dict):
            return False
        run, session = announcement.get("run"), announcement.get("session")
        if type(run) is not int or type(session) is not int:
            return False
        before = self.sessions.get(run)
        self.sessions[run] = session
        return before is not None and before != session


# ----- timeouts ------------------------------------------------------------------------------
class Watchdog:
    """A deadline ``timeout`` seconds after the last ``arm``, on an injectable clock.

    Parameters
    ----------
    timeout : float
        Seconds, > 0.
    clock : callable, optional
        Returns seconds; ``time.monotonic`` by default (wall time, never sim time).
    """

    def __init__(self, timeout: float, clock: Callable[[], float] = time.monotonic):
        self.timeout = float(timeout)
        self.clock = clock
        self.deadline: float | None = None

    def arm(self) -> None:
        """Start (or restart) the countdown."""
        self.deadline = self.clock() + self.timeout

    kick = arm

    def disarm(self) -> None:
        self.deadline = None

    @property
    def armed(self) -> bool:
        return self.deadline is not None

    def expired(self) -> bool:
        """True once the clock has reached the deadline of an armed watchdog."""
        return self.deadline is not None and self.clock() >= self.deadline

    def remaining(self) -> float:
        """Seconds left (``inf`` when disarmed, never negative)."""
        if self.deadline is None:
            return math.inf
        return max(0.0, self.deadline - self.clock())


# ----- the learner's bookkeeping -------------------------------------------------------------
class BatchBook:
    """The batch the learner waits for, which try it is, and why earlier tries failed.

    Parameters
    ----------
    run : int
        The learner's run id.
    max_retries : int
        Tries after the first; a batch is given up after ``1 + max_retries`` failures.
    """

    def __init__(self, run: int, max_retries: int):
        if max_retries < 0:
            raise ValueError(f"max_retries = {max_retries}: expected >= 0")
        self.run = int(run)
        self.max_retries = int(max_retries)
        self.batch: int | None = None
        self.size = 0
        self.attempt = 0
        self.failures: list[str] = []

    def begin(self, batch: int, size: int) -> None:
        """Wait for a new batch of ``size`` rollouts (first try)."""
        self.batch, self.size, self.attempt = int(batch), int(size), 0
        self.failures = []

    def fail(self, reason: str) -> bool:
        """Record that the current try failed; True if another try is allowed (then counted)."""
        self.failures.append(reason)
        if self.attempt >= self.max_retries:
            return False
        self.attempt += 1
        return True

    @property
    def tries(self) -> int:
        return self.attempt + 1

    def identity(self) -> tuple[int, int, int]:
        """``(run, batch, attempt)`` of the current try."""
        return (self.run, self.batch, self.attempt)

    def expects(self, header: Trajectory, T: int) -> bool:
        """Whether a trajectory (of any shard) with ``header`` is one of the current try."""
        return (self.batch is not None and header.run == self.run
                and header.batch == self.batch and header.steps == T
                and header.attempt == self.attempt)

    def matches_event(self, event: dict) -> bool:
        """Whether a simulator status event (a dict) is about the current try."""
        try:
            return (self.batch is not None and int(event["run"]) == self.run
                    and int(event["batch"]) == self.batch
                    and int(event["attempt"]) == self.attempt)
        except (KeyError, TypeError, ValueError):
            return False

    def summary(self) -> str:
        """The failures of this batch, for an error message."""
        return "; ".join(f"try {i + 1}: {r}" for i, r in enumerate(self.failures))

"""The lockstep protocol of the node graph, as plain Python (no rclpy).

Every batch and lockstep message is a ``std_msgs/Float64MultiArray`` whose ``data`` starts
with a fixed five-number preamble kept in the layout's padding (``layout.data_offset = 5``),
followed by the payload in row-major order; ``layout.dim`` describes the payload only::

    data = [run, batch, step, aux0, aux1, payload...]

``run`` is the learner's run id (a random 31-bit integer), so messages of another run are
*foreign*; ``batch`` is ``runner.Batch.index``; ``step`` is the time step ``t``. The messages,
their preambles and payloads (``B`` rollouts, ``T`` steps, ``n = 2 R`` states, ``R`` robots):

=====================  ====================================  ===================================
topic                  preamble ``[run, batch, step, aux0,   payload
                       aux1]``
=====================  ====================================  ===================================
``/learner/batch``     ``[run, batch, attempt, B,            ``[seed, fingerprint]`` (2,)
                       n_samples]``
``/<robot>/feed...``   ``[run, batch, 0, law_code, gain]``   ``kff[:, :, 2r:2r+2]`` (B, T, 2)
``/sim/state``         ``[run, batch, t, sim_time, epoch]``  ``x_t`` (B, n)
``/<robot>/command``   ``[run, batch, t, r, epoch]``         ``u_t`` of robot ``r`` (B, 2)
``/sim/trajectory``    ``[run, batch, T, B, attempt]``       ``[x; u]`` (B, 2T + 1, n): rows
                                                             ``0..T`` are ``x_0..x_T``, rows
                                                             ``T+1..2T`` are ``u_0..u_{T-1}``
=====================  ====================================  ===================================

``attempt`` counts the learner's tries of one batch (0 first); ``epoch`` counts the batches
the simulator has started (1, 2, ...), so a command or state left over from an aborted try is
*stale* even though it has the same run, batch and step as one of the new try. ``fingerprint``
is ``scenario_fingerprint(scenario)``; the simulator refuses a batch of another scenario.

The classes here decide what the nodes do with a message, and are tested without ROS:
``StepBarrier`` (the simulator's wait for every robot's command), ``ControllerState`` (a
controller's feedforward and pending state), ``Watchdog`` (a step timeout on an injected
clock) and ``BatchBook`` (the learner's retry count and the identity it expects).
"""

from __future__ import annotations

import math
import time
import zlib
from typing import Callable, NamedTuple, Sequence

import numpy as np

#: Number of preamble values before the payload (``layout.data_offset``).
PREAMBLE = 5

# ----- names ---------------------------------------------------------------------------------
TOPIC_CLOCK = "/clock"
TOPIC_BATCH = "/learner/batch"
TOPIC_STATE = "/sim/state"
TOPIC_TRAJECTORY = "/sim/trajectory"
TOPIC_STATUS = "/sim/status"
TOPIC_PROGRESS = "/learner/progress"
TOPIC_COST = "/learner/cost"
TOPIC_ROBUSTNESS = "/learner/robustness"
TOPIC_LAM = "/learner/lam"
SERVICE_RUN_BATCH = "/simulator/run_batch"
SERVICE_RESET = "/simulator/reset"
FRAME = "world"

#: ``layout.dim`` labels of each payload.
LABELS_SPEC = ("spec",)
LABELS_FEEDFORWARD = ("rollout", "step", "input")
LABELS_STATE = ("rollout", "state")
LABELS_COMMAND = ("rollout", "input")
LABELS_TRAJECTORY = ("rollout", "x_then_u", "state")

#: The ways a message can be dropped; each node counts them.
DROP_REASONS = ("stale", "duplicate", "foreign", "unexpected", "malformed")


def robot_topic(robot: str, leaf: str) -> str:
    """``/<robot>/<leaf>``: ``feedforward``, ``command``, ``cmd_vel``, ``pose`` or ``path``."""
    return f"/{robot}/{leaf}"


class ProtocolError(ValueError):
    """A message does not follow the protocol (bad preamble, layout or payload shape)."""


class Header(NamedTuple):
    """The preamble of a message (see the module docstring for the meaning of aux0/aux1)."""

    run: int
    batch: int
    step: int
    aux0: float
    aux1: float


# ----- encoding ------------------------------------------------------------------------------
def pack(run: int, batch: int, step: int, payload, labels: Sequence[str],
         aux: tuple[float, float] = (0.0, 0.0)):
    """Encode a preamble and a payload.

    Parameters
    ----------
    run, batch, step : int
    payload : array_like
        Any shape; written row-major.
    labels : sequence of str
        One label per payload axis (``layout.dim[i].label``).
    aux : (float, float)

    Returns
    -------
    dims : tuple of (label, size, stride)
        The ``MultiArrayDimension`` values: ``stride`` of axis ``i`` is the product of the
        sizes of axes ``i..`` (the std_msgs convention), so ``dims[0][2]`` is the payload size.
    flat : (5 + payload.size,) float64 array
    """
    payload = np.asarray(payload, dtype=np.float64)
    if len(labels) != payload.ndim:
        raise ProtocolError(f"{len(labels)} labels {list(labels)} for a payload of shape "
                            f"{payload.shape}")
    flat = np.empty(PREAMBLE + payload.size)
    flat[0] = run
    flat[1] = batch
    flat[2] = step
    flat[3] = aux[0]
    flat[4] = aux[1]
    flat[PREAMBLE:].reshape(payload.shape)[...] = payload
    return dims_of(payload.shape, labels), flat


def dims_of(shape: Sequence[int], labels: Sequence[str]) -> tuple:
    """``(label, size, stride)`` of a row-major payload of ``shape``."""
    strides = []
    acc = 1
    for size in reversed(shape):
        acc *= int(size)
        strides.append(acc)
    return tuple((str(lab), int(size), stride)
                 for lab, size, stride in zip(labels, shape, reversed(strides)))


def _integer(v: float, what: str) -> int:
    if not (math.isfinite(v) and v == int(v)):
        raise ProtocolError(f"preamble {what} = {v!r} is not an integer")
    return int(v)


def unpack(flat, data_offset: int, dims: Sequence[tuple]) -> tuple[Header, np.ndarray]:
    """Decode a message: its ``Header`` and a read-only-by-convention view of the payload.

    Parameters
    ----------
    flat : 1-D float64 array
        ``np.frombuffer(msg.data, np.float64)``; the payload is a view of it, no copy.
    data_offset : int
        ``msg.layout.data_offset``; at least ``PREAMBLE``.
    dims : sequence of (label, size, stride)
        Only the sizes are used; the payload has shape ``(size_0, size_1, ...)``.

    Raises
    ------
    ProtocolError
        If the preamble is missing or not integral where it must be, or ``flat`` is too short.
    """
    flat = np.asarray(flat)
    if data_offset < PREAMBLE:
        raise ProtocolError(f"data_offset = {data_offset}: expected >= {PREAMBLE} "
                            f"(run, batch, step, aux0, aux1)")
    shape = tuple(int(d[1]) for d in dims)
    size = math.prod(shape)
    if flat.ndim != 1 or flat.shape[0] < data_offset + size:
        raise ProtocolError(f"{flat.shape[0]} values for an offset of {data_offset} and a "
                            f"payload of shape {shape}")
    header = Header(_integer(flat[0], "run"), _integer(flat[1], "batch"),
                    _integer(flat[2], "step"), float(flat[3]), float(flat[4]))
    return header, flat[data_offset:data_offset + size].reshape(shape)


# ----- the batch spec and the trajectory ---------------------------------------------------
class BatchSpec(NamedTuple):
    """What the simulator needs to run a batch (sent on ``/learner/batch``)."""

    run: int
    batch: int
    attempt: int
    size: int
    n_samples: int
    seed: int
    fingerprint: int

    @property
    def key(self) -> tuple[int, int, int]:
        return (self.run, self.batch, self.attempt)


def pack_spec(spec: BatchSpec):
    """``pack`` of a batch spec: preamble ``[run, batch, attempt, B, n_samples]``."""
    if not 0 <= spec.seed < 2 ** 53:
        raise ProtocolError(f"seed {spec.seed} does not fit a float64 exactly (0 <= seed < 2^53)")
    return pack(spec.run, spec.batch, spec.attempt, [float(spec.seed), float(spec.fingerprint)],
                LABELS_SPEC, aux=(spec.size, spec.n_samples))


def read_spec(header: Header, payload: np.ndarray) -> BatchSpec:
    """The ``BatchSpec`` of a decoded ``/learner/batch`` message.

    Raises
    ------
    ProtocolError
        For a payload that is not ``[seed, fingerprint]``, ``B < 1`` or ``n_samples``
        outside ``0..B``.
    """
    if payload.shape != (2,):
        raise ProtocolError(f"batch spec payload of shape {payload.shape}: expected (2,) "
                            f"[seed, fingerprint]")
    B = _integer(header.aux0, "B")
    N = _integer(header.aux1, "n_samples")
    seed = _integer(float(payload[0]), "seed")
    if B < 1 or not 0 <= N <= B or seed < 0 or header.step < 0:
        raise ProtocolError(f"batch spec B={B}, n_samples={N}, seed={seed}, "
                            f"attempt={header.step}: expected B >= 1, 0 <= n_samples <= B, "
                            f"seed >= 0, attempt >= 0")
    return BatchSpec(header.run, header.batch, header.step, B, N, seed,
                     _integer(float(payload[1]), "fingerprint"))


def trajectory_payload(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``x (B, T+1, n)`` over ``u (B, T, n)`` as one ``(B, 2T+1, n)`` array."""
    return np.concatenate([x, u], axis=1)


def split_trajectory(payload: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """``x (B, T+1, n)`` and ``u (B, T, n)`` (contiguous copies) of a trajectory payload."""
    if payload.ndim != 3 or payload.shape[1] != 2 * T + 1:
        raise ProtocolError(f"trajectory payload of shape {payload.shape}: expected "
                            f"(B, {2 * T + 1}, n)")
    return (np.ascontiguousarray(payload[:, :T + 1]), np.ascontiguousarray(payload[:, T + 1:]))


# ----- scenario identity ---------------------------------------------------------------------
def scenario_fingerprint(scenario) -> int:
    """CRC-32 of everything the simulation of a scenario depends on (a 32-bit int).

    Two nodes that loaded the same scenario (even from different paths) agree; a different
    initial state, step, horizon, dynamics, bound, noise or task does not.
    """
    m = scenario.model
    crc = zlib.crc32(np.array([m.dt, m.T, m.n], dtype=np.float64).tobytes())
    for a in (m.x0, m.F, m.umax, np.asarray(scenario.noise_std, dtype=np.float64),
              *m.pred.arrays, m.gamma, m.rho_max, m.tparams, m.mix):
        crc = zlib.crc32(np.ascontiguousarray(a).tobytes(), crc)
    return crc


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

    def classify(self, r: int, header: Header) -> str | None:
        """The drop reason of a command for robot ``r`` with ``header``, or None to accept."""
        if self.run is None or header.run != self.run:
            return "foreign"
        if not self.active:
            return "stale"
        got = (header.batch, header.aux1, header.step)
        want = (self.batch, self.epoch, self.step)
        if got == want:
            return "duplicate" if self._have[r] else None
        if got < want:
            return "stale"
        if got > want:
            return "unexpected"
        return "malformed"                              # a NaN epoch

    def offer(self, r: int, header: Header, u_r: np.ndarray) -> str:
        """Offer robot ``r``'s command ``u_r (B, 2)``; returns the verdict (class docstring)."""
        if not 0 <= r < self.R:
            raise IndexError(f"robot index {r} outside 0..{self.R - 1}")
        verdict = self.classify(r, header)
        if verdict is None and (u_r.shape != (self.u.shape[0], 2) or header.aux0 != r):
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
    header: Header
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

    def set_feedforward(self, header: Header, feedforward, size: int) -> _Pending | None:
        """Hold the feedforward of ``(header.run, header.batch)`` for ``size`` rollouts.

        ``feedforward`` is kept as given (the node decides its layout); ``header.aux0`` is the
        law code and ``header.aux1`` the gain. Returns the pending state that can be answered
        now (marked answered), or None. An older batch of the same run is ignored (stale),
        except batch 1: a learner restarted with the same fixed ``run_id`` begins again there,
        so batch 1 starts the run afresh (the learner publishes its batches in order).
        """
        if (self.ff_key is not None and header.run == self.ff_key[0]
                and header.batch < self.ff_key[1]):
            if header.batch != 1:
                self._drop("stale")
                return None
            self.answered = None               # the run starts again
            if self.pending is not None and self.pending.header.batch != 1:
                self._discard_pending(header.run)
        self.ff_key = (header.run, header.batch)
        self.ff_size = int(size)
        self.law = int(header.aux0)
        self.gain = float(header.aux1)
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

    def _mark(self, h: Header) -> None:
        self.answered = (h.run, h.batch, h.aux1, h.step)

    def offer_state(self, header: Header, x: np.ndarray) -> str:
        """Decide about the state ``x (B, n)`` with ``header``; see the class docstring.

        A ``'pending'`` state is copied, so ``x`` may be a view of the message.
        """
        h = header
        if not 0 <= h.step < self.T or x.ndim != 2 or not math.isfinite(h.aux1):
            return self._drop("malformed")
        ff = self.ff_key
        if ff is None or h.run != ff[0] or h.batch > ff[1]:
            p = self.pending
            if p is not None:
                if (p.header.run == h.run and p.header.batch == h.batch
                        and (p.header.aux1, p.header.step) >= (h.aux1, h.step)):
                    return self._drop("stale")      # an older copy of the one we hold
                self._discard_pending(h.run)
            self.pending = _Pending(h, np.array(x))
            return "pending"
        if h.batch < ff[1]:
            return self._drop("stale")
        a = self.answered
        if a is not None and a[:2] == (h.run, h.batch):
            key, done = (h.aux1, h.step), a[2:]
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

    def expects(self, header: Header, T: int) -> bool:
        """Whether a trajectory message with ``header`` is the one of the current try."""
        return (self.batch is not None and header.run == self.run
                and header.batch == self.batch and header.step == T
                and header.aux0 == self.size and header.aux1 == self.attempt)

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

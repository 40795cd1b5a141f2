"""The messages of the node graph, as plain Python (no rclpy): names, headers, payloads.

Every batch and lockstep message is a ``std_msgs/Float64MultiArray``: a **named header** of a
few numbers, then the payload in row-major order. ``layout.data_offset`` is the header's
length and ``layout.dim`` describes the payload only (its labels are checked). The header's
first value is the message kind (a code per topic, below), so a message on the wrong topic
is rejected, never misread. Each header is a small frozen dataclass; ``encode`` and
``decode`` are the one place that turns them into numbers and back, and nothing else in the
package indexes header slots.

``B`` rollouts (of this shard), ``T`` steps, ``n = 2 R`` states, ``R`` robots, ``N`` samples.
``P`` is the shard's topic prefix: empty with one simulator, ``/shard_k`` with several.

==========================  ====  ===========================================  ====================
topic                       kind  header fields (after ``kind``)               payload
==========================  ====  ===========================================  ====================
``P/learner/batch``         1     ``BatchSpec``: run, batch, attempt,          none (0,)
                                  first_row, size, n_samples, seed,
                                  fingerprint
``P/<robot>/feedforward``   2     ``Feedforward``: run, batch, robot,          ``k`` (B, T, 2)
                                  first_row, law_code, gain, fingerprint
``P/learner/update``        3     ``RobotUpdate``: run, batch, attempt,        ``w`` (N,), (R·N,)
                                  first_row, size, batch_size, draws,          or (0,)
                                  updates, restart, lam, law_code, gain,
                                  seed, fingerprint
``P/simulator/state``       4     ``State``: run, batch, epoch, step,          ``x_t`` (B, n)
                                  sim_time
``P/<robot>/command``       5     ``Command``: run, batch, epoch, step,        ``u_t`` (B, 2)
                                  robot
``P/simulator/trajectory``  6     ``Trajectory``: run, batch, attempt,         ``[x; u]``
                                  first_row, steps                             (B, 2T+1, n)
``P/<robot>/block``         7     ``BlockReport``: run, batch, updates,        ``[theta, cov]``
                                  robot                                        (T, 6)
``P/<robot>/restore``       8     ``BlockRestore``: run, batch, updates,       ``[theta, cov,
                                  robot, draws, batch_size, alpha, seed,       theta_hat]`` (T, 8)
                                  fingerprint
``/deploy/plan``            9     ``PlanHeader``: plan_id, first_step,         ``k`` (T - first,
                                  pose_step, stamp_sec, stamp_nanosec,         m)
                                  fingerprint
==========================  ====  ===========================================  ====================

``run`` is the learner's run id (a random 31-bit integer), so messages of another run are
*foreign*; ``batch`` is ``runner.Batch.index``; ``attempt`` counts the learner's tries of a
batch (0 first); ``epoch`` counts the batches a simulator has started, so a message left over
from an aborted try is *stale*; ``first_row`` is the shard's first row of the batch
(``shards.split_rows``); ``fingerprint`` is ``scenario_fingerprint``; ``seed`` the run seed
(exact below ``2^53``). ``RobotUpdate`` (``learning: robots``) tells every controller the
weights ``w`` of the previous batch's samples (``updates`` is the count of updates the robot
must have applied once it applied them), how many samples to ``draw`` and how many rows the
whole batch has; ``BlockReport`` is the controller's answer: its ``theta_r (T, 2)`` and
``cov_r (T, 2, 2)`` (flattened to 4 columns) after ``updates`` updates. The trajectory's
rows ``0..T`` are ``x_0..x_T`` and rows ``T+1..2T`` are ``u_0..u_{T-1}``. ``BlockRestore``
gives a controller that lost its block (it died and was respawned; it said so with a
``lost_state`` event on ``P/<robot>/status``) the block after ``updates`` updates as it was when
it prepared batch ``batch`` (``draws`` samples of ``batch_size`` rows), from the learner's
copies of its reports (``decentral.BlockCopies``).

Two JSON topics complete it: ``/learner/run`` (latched ``std_msgs/String``) announces the run
(run id, scenario file and fingerprint, learning, shards), so that a node refusing another
scenario can name both files; ``P/simulator/status`` and ``P/<robot>/status`` carry events.

The rules about what a node does with a message (``StepBarrier``, ``ControllerState``,
``Watchdog``, ``BatchBook``) are in ``lockstep``.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, fields
from typing import ClassVar, Sequence

import numpy as np

# ----- names ---------------------------------------------------------------------------------
# Each node names what it publishes and serves relative to itself: the simulator ``~/state``
# (in shard P: ``P/simulator/state``), the learner ``~/progress``, a controller ``command`` in
# its robot's namespace (``P/<robot>/command``); one prefix per node (the simulator's topics
# were ``/sim/*`` beside the services ``/simulator/*``: CHANGELOG.md). The constants are the
# names as resolved with one shard (P empty), what ``ros2 topic list`` shows; ``relative``
# gives the name within a shard's namespace.
SIMULATOR = "simulator"
LEARNER = "learner"
TOPIC_CLOCK = "/clock"
TOPIC_RUN = "/learner/run"
TOPIC_BATCH = "/learner/batch"
TOPIC_UPDATE = "/learner/update"
TOPIC_STATE = "/simulator/state"
TOPIC_TRAJECTORY = "/simulator/trajectory"
TOPIC_STATUS = "/simulator/status"
TOPIC_PROGRESS = "/learner/progress"
TOPIC_COST = "/learner/cost"
TOPIC_ROBUSTNESS = "/learner/robustness"
TOPIC_LAM = "/learner/lam"
SERVICE_RUN_BATCH = "/simulator/run_batch"
SERVICE_RESET = "/simulator/reset"
FRAME = "world"
#: The leaves of a robot's topics ``P/<robot>/<leaf>`` (``robot_topic``): its controller's
#: outputs (command, block, status, cmd_vel) and inputs (feedforward, restore), and the
#: simulator's display of the robot (pose, path).
LEAF_COMMAND = "command"
LEAF_FEEDFORWARD = "feedforward"
LEAF_BLOCK = "block"
LEAF_RESTORE = "restore"
LEAF_STATUS = "status"
LEAF_CMD_VEL = "cmd_vel"
LEAF_POSE = "pose"
LEAF_PATH = "path"

#: The ways a message can be dropped; each node counts them.
DROP_REASONS = ("stale", "duplicate", "foreign", "unexpected", "malformed")


def relative(name: str, prefix: str = "") -> str:
    """A name of the constants above within shard ``prefix`` (``''`` or ``/shard_k``), as a
    name relative to the root namespace: ``relative(TOPIC_BATCH, '/shard_1')`` is
    ``'shard_1/learner/batch'``.
    """
    return f"{prefix}{name}".lstrip("/")


def robot_topic(robot: str, leaf: str, prefix: str = "") -> str:
    """``P/<robot>/<leaf>``: ``feedforward``, ``command``, ``block``, ``status``, ``cmd_vel``,
    ``pose`` or ``path``.
    """
    return f"{prefix}/{robot}/{leaf}"


class ProtocolError(ValueError):
    """A message does not follow the protocol (kind, header, layout or payload shape)."""


# ----- headers -------------------------------------------------------------------------------
_TYPES = {"int": int, "float": float, "bool": bool}
# a header field is a float64 on the wire: integers are exact below 2^53


@dataclass(frozen=True)
class Header:
    """Base of the per-topic headers: ``KIND`` and the payload ``LABELS``."""

    KIND: ClassVar[int] = 0
    LABELS: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def layout(cls) -> tuple[tuple[str, type], ...]:
        """``(name, type)`` of each field, in wire order (after ``kind``)."""
        got = cls.__dict__.get("_layout")
        if got is None:
            got = tuple((f.name, _TYPES[str(f.type)]) for f in fields(cls))
            cls._layout = got
        return got

    @classmethod
    def offset(cls) -> int:
        """``layout.data_offset``: ``kind`` plus the fields."""
        return 1 + len(cls.layout())


@dataclass(frozen=True)
class BatchSpec(Header):
    """What a simulator needs to run its rows of a batch (``P/learner/batch``)."""

    KIND: ClassVar[int] = 1
    LABELS: ClassVar[tuple[str, ...]] = ("none",)
    run: int
    batch: int
    attempt: int
    first_row: int
    size: int
    n_samples: int
    seed: int
    fingerprint: int
    #: 1: the rows run under the scenario's ``deployment:`` conditions (``train_under``), with
    #: the starts, noise and latency of ``runner.rows_draws``; 0: nominal
    deployment: int = 0

    @property
    def key(self) -> tuple[int, int, int]:
        return (self.run, self.batch, self.attempt)


@dataclass(frozen=True)
class Feedforward(Header):
    """A robot's feedforward of its rows of a batch (``P/<robot>/feedforward``, central)."""

    KIND: ClassVar[int] = 2
    LABELS: ClassVar[tuple[str, ...]] = ("rollout", "step", "input")
    run: int
    batch: int
    robot: int
    first_row: int
    law_code: int
    gain: float
    fingerprint: int


@dataclass(frozen=True)
class RobotUpdate(Header):
    """The learner's per-batch word to every controller (``P/learner/update``, robots)."""

    KIND: ClassVar[int] = 3
    LABELS: ClassVar[tuple[str, ...]] = ("sample",)
    run: int
    batch: int
    attempt: int
    first_row: int
    size: int
    batch_size: int
    draws: int
    updates: int
    restart: bool
    lam: float
    law_code: int
    gain: float
    seed: int
    fingerprint: int


@dataclass(frozen=True)
class State(Header):
    """The states ``x_t`` of a shard's rollouts (``P/simulator/state``)."""

    KIND: ClassVar[int] = 4
    LABELS: ClassVar[tuple[str, ...]] = ("rollout", "state")
    run: int
    batch: int
    epoch: int
    step: int
    sim_time: float


@dataclass(frozen=True)
class Command(Header):
    """A robot's saturated commands ``u_{r,t}`` (``P/<robot>/command``)."""

    KIND: ClassVar[int] = 5
    LABELS: ClassVar[tuple[str, ...]] = ("rollout", "input")
    run: int
    batch: int
    epoch: int
    step: int
    robot: int


@dataclass(frozen=True)
class Trajectory(Header):
    """A shard's whole rollouts after ``steps`` steps (``P/simulator/trajectory``)."""

    KIND: ClassVar[int] = 6
    LABELS: ClassVar[tuple[str, ...]] = ("rollout", "x_then_u", "state")
    run: int
    batch: int
    attempt: int
    first_row: int
    steps: int


@dataclass(frozen=True)
class BlockReport(Header):
    """A robot's exploration block after ``updates`` updates (``P/<robot>/block``, robots)."""

    KIND: ClassVar[int] = 7
    LABELS: ClassVar[tuple[str, ...]] = ("step", "theta_then_cov")
    run: int
    batch: int
    updates: int
    robot: int


@dataclass(frozen=True)
class BlockRestore(Header):
    """A lost block given back to a respawned controller (``P/<robot>/restore``, robots)."""

    KIND: ClassVar[int] = 8
    LABELS: ClassVar[tuple[str, ...]] = ("step", "theta_cov_theta_hat")
    run: int
    batch: int
    updates: int
    robot: int
    draws: int
    batch_size: int
    alpha: float
    seed: int
    fingerprint: int


@dataclass(frozen=True)
class PlanHeader(Header):
    """A replanner's plan (``/deploy/plan``, latched; ``deploy.replan.Plan``).

    The payload is the feedforward ``k_t`` of the steps ``first_step..T-1``,
    ``(T - first_step, m)``; ``pose_step`` the step of the latest pose it planned from;
    ``stamp_sec, stamp_nanosec`` the time it counts its latency from (a ``builtin_interfaces/
    Time``: wall-clock nanoseconds do not fit a float64 exactly; 0 for the pre-start plan,
    "the start"); ``fingerprint`` the scenario's, so a controller refuses another scenario's.
    """

    KIND: ClassVar[int] = 9
    LABELS: ClassVar[tuple[str, ...]] = ("step", "input")
    plan_id: int
    first_step: int
    pose_step: int
    stamp_sec: int
    stamp_nanosec: int
    fingerprint: int


HEADERS = (BatchSpec, Feedforward, RobotUpdate, State, Command, Trajectory, BlockReport,
           BlockRestore, PlanHeader)
_BY_KIND = {cls.KIND: cls for cls in HEADERS}


# ----- encoding ------------------------------------------------------------------------------
def dims_of(shape: Sequence[int], labels: Sequence[str]) -> tuple:
    """``(label, size, stride)`` of a row-major payload of ``shape`` (the std_msgs convention:
    the stride of axis ``i`` is the product of the sizes of axes ``i..``).
    """
    strides = []
    acc = 1
    for size in reversed(shape):
        acc *= int(size)
        strides.append(acc)
    return tuple((str(lab), int(size), stride)
                 for lab, size, stride in zip(labels, shape, reversed(strides)))


_DIMS: dict = {}


def _dims_cached(shape: tuple, labels: tuple) -> tuple:
    key = (shape, labels)
    got = _DIMS.get(key)
    if got is None:
        got = dims_of(shape, labels)
        if len(_DIMS) < 1024:
            _DIMS[key] = got
    return got


def encode(header: Header, payload=None):
    """Encode a header and its payload.

    Parameters
    ----------
    header : Header
        One of ``HEADERS``.
    payload : array_like or None
        Shape with one axis per ``header.LABELS``; None: an empty payload ``(0,)``.

    Returns
    -------
    dims : tuple of (label, size, stride)
        The ``MultiArrayDimension`` values.
    flat : (offset + payload.size,) float64 array
    offset : int
        ``layout.data_offset``.
    """
    cls = type(header)
    payload = _EMPTY if payload is None else np.asarray(payload, dtype=np.float64)
    if len(cls.LABELS) != payload.ndim:
        raise ProtocolError(f"{cls.__name__}: {len(cls.LABELS)} labels {list(cls.LABELS)} for "
                            f"a payload of shape {payload.shape}")
    layout = cls.layout()
    off = 1 + len(layout)
    flat = np.empty(off + payload.size)
    flat[:off] = [cls.KIND] + [getattr(header, name) for name, _ in layout]
    flat[off:].reshape(payload.shape)[...] = payload
    return _dims_cached(payload.shape, cls.LABELS), flat, off


_EMPTY = np.zeros(0)


def _convert(values: list, layout) -> list:
    """The header values as the fields' Python types; ``ProtocolError`` if not integral, or
    a float field not finite (NaN or inf in a header is damage, never a value: dropped as
    malformed rather than read as, say, another law's gain).
    """
    out = []
    for v, (name, kind) in zip(values, layout):
        if kind is float:
            if not math.isfinite(v):
                raise ProtocolError(f"header {name} = {v!r} is not finite")
            out.append(v)
            continue
        try:
            iv = int(v)
        except (ValueError, OverflowError):
            iv = None
        if iv is None or iv != v:
            raise ProtocolError(f"header {name} = {float(v)!r} is not an integer")
        if kind is bool:
            if iv not in (0, 1):
                raise ProtocolError(f"header {name} = {float(v)!r} is not 0 or 1")
            out.append(bool(iv))
        else:
            out.append(iv)
    return out


def kind_of(flat) -> str:
    """The header class name a message's ``kind`` value names (for error messages)."""
    if len(flat) == 0:
        return "an empty message"
    cls = _BY_KIND.get(float(flat[0]))
    return f"a {cls.__name__} message" if cls is not None else f"kind {float(flat[0])!r}"


def decode(cls: type[Header], flat, data_offset: int, dims: Sequence[tuple]):
    """Decode a message that should carry a ``cls`` header.

    Parameters
    ----------
    cls : one of ``HEADERS``
    flat : 1-D float64 array
        ``np.frombuffer(msg.data, np.float64)``; the payload is a view of it, no copy.
    data_offset : int
        ``msg.layout.data_offset``.
    dims : sequence of (label, size, stride)
        ``msg.layout.dim``; the labels must be ``cls.LABELS``.

    Returns
    -------
    header : cls
    payload : view of ``flat``, shape ``(size_0, size_1, ...)``

    Raises
    ------
    ProtocolError
        For another kind, a header of the wrong length, a non-integral integer field, other
        payload labels, or too few values.
    """
    flat = np.asarray(flat)
    layout = cls.layout()
    off = 1 + len(layout)
    if flat.ndim != 1 or flat.shape[0] < 1 or flat[0] != cls.KIND:
        raise ProtocolError(f"{kind_of(flat) if flat.ndim == 1 else 'not a message'}, "
                            f"expected a {cls.__name__} message (kind {cls.KIND})")
    if data_offset != off:
        raise ProtocolError(f"{cls.__name__}: data_offset = {data_offset}, expected {off} "
                            f"(kind and {', '.join(n for n, _ in layout)})")
    labels = tuple(d[0] for d in dims)
    if labels != cls.LABELS:
        raise ProtocolError(f"{cls.__name__}: payload labels {list(labels)}, expected "
                            f"{list(cls.LABELS)}")
    shape = tuple(int(d[1]) for d in dims)
    size = math.prod(shape)
    if flat.shape[0] < off + size:
        raise ProtocolError(f"{cls.__name__}: {flat.shape[0]} values for a header of {off} "
                            f"and a payload of shape {shape}")
    header = cls(*_convert(flat[1:off].tolist(), layout))
    return header, flat[off:off + size].reshape(shape)


# ----- checks of particular messages ---------------------------------------------------------
def check_spec(spec: BatchSpec) -> BatchSpec:
    """A ``BatchSpec`` whose numbers make sense, else ``ProtocolError``."""
    if (spec.size < 1 or spec.first_row < 0 or spec.n_samples < 0 or spec.seed < 0
            or spec.attempt < 0 or spec.deployment not in (0, 1)):
        raise ProtocolError(f"batch spec size={spec.size}, first_row={spec.first_row}, "
                            f"n_samples={spec.n_samples}, seed={spec.seed}, "
                            f"attempt={spec.attempt}, deployment={spec.deployment}: expected "
                            f"size >= 1, deployment 0 or 1 and the others >= 0")
    return spec


def check_seed(seed: int) -> int:
    """A seed that a float64 header carries exactly (``0 <= seed < 2^53``)."""
    if not 0 <= seed < 2 ** 53:
        raise ProtocolError(f"seed {seed} does not fit a float64 exactly (0 <= seed < 2^53)")
    return seed


def check_update(h: RobotUpdate, w: np.ndarray) -> RobotUpdate:
    """A ``RobotUpdate`` whose rows and weights make sense, else ``ProtocolError``."""
    if not (h.batch_size >= 1 and 0 <= h.draws <= h.batch_size and h.size >= 1
            and 0 <= h.first_row and h.first_row + h.size <= h.batch_size and h.updates >= 0):
        raise ProtocolError(f"update of batch {h.batch}: rows {h.first_row}..+{h.size} of "
                            f"{h.batch_size} with {h.draws} samples, {h.updates} updates")
    if w.ndim not in (1, 2) or (w.size and not np.all(np.isfinite(w))):
        raise ProtocolError(f"update of batch {h.batch}: weights of shape {w.shape} "
                            f"(expected (N,) or, weighting per_robot, (R, N); finite)")
    return h


def trajectory_payload(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``x (B, T+1, n)`` over ``u (B, T, n)`` as one ``(B, 2T+1, n)`` array."""
    return np.concatenate([x, u], axis=1)


def split_trajectory(payload: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """``x (B, T+1, n)`` and ``u (B, T, n)`` (contiguous copies) of a trajectory payload."""
    if payload.ndim != 3 or payload.shape[1] != 2 * T + 1:
        raise ProtocolError(f"trajectory payload of shape {payload.shape}: expected "
                            f"(B, {2 * T + 1}, n)")
    return (np.ascontiguousarray(payload[:, :T + 1]), np.ascontiguousarray(payload[:, T + 1:]))


def block_payload(theta: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``theta (T, 2)`` beside ``cov (T, 2, 2)`` flattened: ``(T, 6)``."""
    return np.concatenate([theta, cov.reshape(cov.shape[0], 4)], axis=1)


def restore_payload(theta: np.ndarray, cov: np.ndarray, theta_hat: np.ndarray) -> np.ndarray:
    """``[theta (T, 2), cov (T, 4), theta_hat (T, 2)]``: ``(T, 8)``."""
    return np.concatenate([block_payload(theta, cov), theta_hat], axis=1)


def split_restore(payload: np.ndarray, T: int):
    """``theta (T, 2)``, ``cov (T, 2, 2)``, ``theta_hat (T, 2)`` of a restore's payload,
    finite, else ``ProtocolError``.
    """
    if payload.shape != (T, 8) or not np.all(np.isfinite(payload)):
        raise ProtocolError(f"restore payload of shape {payload.shape}: expected ({T}, 8), "
                            f"finite")
    theta, cov = split_block(np.ascontiguousarray(payload[:, :6]), T)
    return theta, cov, payload[:, 6:].copy()


def split_block(payload: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """``theta (T, 2)`` and ``cov (T, 2, 2)`` of a block report's payload."""
    if payload.shape != (T, 6):
        raise ProtocolError(f"block payload of shape {payload.shape}: expected ({T}, 6)")
    return payload[:, :2].copy(), payload[:, 2:].reshape(T, 2, 2).copy()


# ----- scenario identity ---------------------------------------------------------------------
def scenario_fingerprint(scenario) -> int:
    """CRC-32 of everything the nodes compute with (a 32-bit int).

    Two nodes that loaded the same scenario (even from different paths) agree; a different
    initial state, step, horizon, dynamics, bound, noise, task, PI^2 setting or deployment
    section does not (the
    controllers of ``learning: robots`` run PI^2's exploration themselves).
    """
    m = scenario.model
    crc = zlib.crc32(np.array([m.dt, m.T, m.n], dtype=np.float64).tobytes())
    for a in (m.x0, m.F, m.umax, np.asarray(scenario.noise_std, dtype=np.float64),
              *m.pred.arrays, m.gamma, m.rho_max, m.tparams, m.mix):
        crc = zlib.crc32(np.ascontiguousarray(a).tobytes(), crc)
    crc = zlib.crc32(repr(sorted(vars(scenario.pi2).items())).encode(), crc)
    if getattr(scenario, "deployment", None) is not None:     # the conditions rows run under
        crc = zlib.crc32(repr(sorted(scenario.deployment.as_dict().items())).encode(), crc)
    return crc


def fingerprint_refusal(what: str, theirs: int, mine: int, my_file: str,
                        their_file: str | None) -> str:
    """The message of a node that refuses a message of another scenario (names both files)."""
    where = their_file if their_file else "unknown: no announcement on /learner/run yet"
    return (f"{what} is for another scenario: fingerprint {theirs} (the learner's scenario "
            f"file: {where}) differs from mine {mine} (my scenario file: {my_file}); start "
            f"every node with the same scenario file")

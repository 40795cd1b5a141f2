"""What the node graph sends over the network: bytes per step, per batch and per training.

The sizes are those of the messages themselves: each payload is encoded with the protocol's
own encoder (``protocol.encode`` of each topic's header) and serialised to CDR with the Jazzy
message definitions (``rosbags``' typestore, the library the recorder uses), so the figures
follow the protocol when it changes. Nothing here needs ROS.

=====================  ==========================================================
symbol                 meaning
=====================  ==========================================================
``N``                  PI^2 samples per iteration
``B = N + 1``          rollouts per batch (the N samples and the mean policy)
``T``                  time steps per rollout
``R``                  robots, ``n = 2 R`` states
``K``                  iterations; a training simulates ``K + 1`` batches
=====================  ==========================================================

A *flow* is one topic between one sender and its receiving nodes. With unicast discovery
(several hosts, or network namespaces, without multicast) DDS sends one copy of a message to
every receiving node, so a flow's bytes are ``copies x occurrences x message size``.

Two modes (issue 7):

* ``central`` (today's): the learner sends every robot its feedforward ``(B, T, 2)`` each
  batch; per step the simulator sends the state of every rollout ``(B, n)`` to each
  controller and each controller answers with its command ``(B, 2)``; the simulator sends
  the whole trajectory ``(B, 2T + 1, n)`` to the learner.
* ``robots`` (decentralised PI^2, being built): each controller draws its own samples, so the
  feedforward is replaced by the ``N`` weights of the iteration (and its lambda), broadcast
  to every controller; the lockstep and the trajectory stay; at the end the learner gathers
  each robot's ``theta (T, 2)`` once. The weights message is modelled here as a
  ``Float64MultiArray`` with the protocol's preamble and ``N`` values until the protocol
  defines it (``weights_message``).

The wire estimate (``on_the_wire``) adds the RTPS, UDP, IPv4 and Ethernet headers with Cyclone
DDS's default fragment and message sizes; acknowledgements, heartbeats and discovery are not
counted (a few small messages per batch).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..core.options import Learning
from . import protocol

#: Default ``clock_every`` of the simulator: ``/clock`` every 10 steps and at batch start/end.
CLOCK_EVERY = 10

# Cyclone DDS defaults and header sizes (bytes) for the wire estimate.
#: ``Internal/FragmentSize``: payload bytes per DATA_FRAG submessage.
FRAGMENT_SIZE = 1344
#: ``General/MaxMessageSize``: largest RTPS message (one UDP datagram).
MAX_MESSAGE_SIZE = 14720
#: RTPS header (20) + INFO_DST (16, unicast) + INFO_TS (12), once per RTPS message.
RTPS_MESSAGE_HEADER = 20 + 16 + 12
#: DATA submessage header (one per unfragmented sample) and DATA_FRAG header (one per fragment).
DATA_HEADER, DATA_FRAG_HEADER = 24, 36
#: UDP header, once per datagram; IPv4 header, once per IP packet or fragment.
UDP_HEADER, IP_HEADER = 8, 20
#: Ethernet MTU, and per frame: header 14, FCS 4, preamble 8, inter-frame gap 12.
MTU, ETHERNET_FRAMING = 1500, 14 + 4 + 8 + 12


# ----- message sizes ----------------------------------------------------------------------------
_TYPES = None


def _typestore():
    global _TYPES
    if _TYPES is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPES = get_typestore(Stores.ROS2_JAZZY)
    return _TYPES


def multiarray_bytes(dims, flat) -> int:
    """CDR size (bytes, with the 4-byte encapsulation header) of a ``Float64MultiArray``.

    Parameters
    ----------
    dims, flat
        What ``protocol.encode`` returns (without the offset): ``(label, size, stride)`` per
        payload axis and the whole ``data`` array (preamble and payload).
    """
    ts = _typestore()
    D = ts.types["std_msgs/msg/MultiArrayDimension"]
    L = ts.types["std_msgs/msg/MultiArrayLayout"]
    M = ts.types["std_msgs/msg/Float64MultiArray"]
    flat = np.asarray(flat, dtype=np.float64)
    msg = M(layout=L(dim=[D(label=lab, size=size, stride=stride) for lab, size, stride in dims],
                     data_offset=flat.size - int(dims[0][2]) if dims else flat.size),
            data=flat)
    return len(ts.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray"))


def clock_bytes() -> int:
    """CDR size of one ``rosgraph_msgs/Clock``."""
    ts = _typestore()
    msg = ts.types["rosgraph_msgs/msg/Clock"](
        clock=ts.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0))
    return len(ts.serialize_cdr(msg, "rosgraph_msgs/msg/Clock"))


def state_message(B: int, n: int):
    """``P/simulator/state``: ``x_t`` of every rollout, ``(B, n)``."""
    return protocol.encode(protocol.State(1, 1, 1, 0, 0.0), np.zeros((B, n)))[:2]


def command_message(B: int):
    """``P/<robot>/command``: one robot's command ``u_{r,t}``, ``(B, 2)``."""
    return protocol.encode(protocol.Command(1, 1, 1, 0, 0), np.zeros((B, 2)))[:2]


def feedforward_message(B: int, T: int):
    """``P/<robot>/feedforward`` (central): one robot's ``k_t`` of every rollout, (B, T, 2)."""
    return protocol.encode(protocol.Feedforward(1, 1, 0, 0, 1, 1.0, 0),
                           np.zeros((B, T, 2)))[:2]


def spec_message(B: int):
    """``P/learner/batch``: the batch spec (a header alone)."""
    return protocol.encode(protocol.BatchSpec(1, 1, 0, 0, B, B - 1, 0, 0))[:2]


def trajectory_message(B: int, T: int, n: int):
    """``P/simulator/trajectory``: ``[x; u]`` of every rollout, ``(B, 2T + 1, n)``."""
    payload = protocol.trajectory_payload(np.zeros((B, T + 1, n)), np.zeros((B, T, n)))
    return protocol.encode(protocol.Trajectory(1, 1, 0, 0, T), payload)[:2]


def update_message(N: int):
    """``P/learner/update`` (robots): the iteration's ``N`` PI^2 weights."""
    h = protocol.RobotUpdate(1, 1, 0, 0, N + 1, N + 1, 1, 0, False, 1.0, 1, 1.0, 0, 0)
    return protocol.encode(h, np.zeros(N))[:2]


def block_message(T: int):
    """``P/<robot>/block`` (robots): one robot's ``theta (T, 2)`` and ``cov (T, 2, 2)``."""
    payload = protocol.block_payload(np.zeros((T, 2)), np.zeros((T, 2, 2)))
    return protocol.encode(protocol.BlockReport(1, 1, 0, 0), payload)[:2]


# ----- flows ------------------------------------------------------------------------------------
class Flow(NamedTuple):
    """One topic from one sender to its receivers.

    ``copies`` messages (one per receiving node) of ``size`` bytes, ``count`` times per batch
    (``per = 'step'``: once per step, ``count = T``; ``'batch'``: ``count`` times in a batch)
    or per training (``per = 'run'``).
    """

    topic: str
    sender: str
    receivers: str
    copies: int
    count: int
    per: str
    size: int

    @property
    def bytes(self) -> int:
        """Bytes of this flow per batch (``per`` step or batch) or per training (``run``)."""
        return self.copies * self.count * self.size


def flows(mode: Learning | str, N: int, T: int, R: int,
          clock_every: int = CLOCK_EVERY) -> list[Flow]:
    """The flows of one batch (and, ``per = 'run'``, of a training) in ``mode``.

    Parameters
    ----------
    mode : Learning or its value, {'central', 'robots'}
    N, T, R : int
        Samples, steps, robots (``B = N + 1``, ``n = 2 R``).
    clock_every : int
        The simulator's ``clock_every``.
    """
    mode = Learning.parse(mode, "mode")
    B, n = N + 1, 2 * R
    out = [
        Flow(protocol.TOPIC_STATE, "simulator", "each controller", R, T, "step",
             multiarray_bytes(*state_message(B, n))),
        Flow(protocol.robot_topic("<robot>", "command"), "each controller", "simulator", R, T,
             "step", multiarray_bytes(*command_message(B))),
        Flow(protocol.TOPIC_CLOCK, "simulator", "controllers and learner", R + 1,
             T // clock_every + 2, "batch", clock_bytes()),
        Flow(protocol.TOPIC_BATCH, "learner", "simulator", 1, 1, "batch",
             multiarray_bytes(*spec_message(B))),
        Flow(protocol.TOPIC_TRAJECTORY, "simulator", "learner", 1, 1, "batch",
             multiarray_bytes(*trajectory_message(B, T, n))),
    ]
    if mode is Learning.CENTRAL:
        out.append(Flow(protocol.robot_topic("<robot>", "feedforward"), "learner",
                        "each controller", R, 1, "batch",
                        multiarray_bytes(*feedforward_message(B, T))))
    else:
        # the learner's word (the N weights) to every controller, and every robot's block
        # (theta and covariance) back before the next batch
        out.append(Flow(protocol.TOPIC_UPDATE, "learner", "each controller", R, 1, "batch",
                        multiarray_bytes(*update_message(N))))
        out.append(Flow(protocol.robot_topic("<robot>", "block"), "each controller", "learner",
                        R, 1, "batch", multiarray_bytes(*block_message(T))))
    return out


def step_bytes(fl: list[Flow]) -> int:
    """Bytes of one lockstep step (the flows sent once per step)."""
    return sum(f.copies * f.size for f in fl if f.per == "step")


def batch_bytes(fl: list[Flow]) -> int:
    """Bytes of one batch: every flow sent per step or per batch."""
    return sum(f.bytes for f in fl if f.per != "run")


def on_the_wire(size: int, framing: int = ETHERNET_FRAMING) -> int:
    """Estimated Ethernet bytes of one message of CDR ``size`` bytes sent to one receiver.

    ``framing`` is added per Ethernet frame: 38 bytes on a real link; 14 (the header) is what
    an interface's byte counters count, e.g. a veth's.

    The sample travels in one DATA submessage if it fits a fragment, else in
    ``ceil(size / FRAGMENT_SIZE)`` DATA_FRAG submessages; these are packed into RTPS messages
    of at most ``MAX_MESSAGE_SIZE`` bytes (one UDP datagram each), which IPv4 fragments into
    packets of at most ``MTU`` bytes, each framed by Ethernet.
    """
    if size <= FRAGMENT_SIZE:
        submessages = [DATA_HEADER + size]
    else:
        k = math.ceil(size / FRAGMENT_SIZE)
        submessages = [DATA_FRAG_HEADER + min(FRAGMENT_SIZE, size - i * FRAGMENT_SIZE)
                       for i in range(k)]
    datagrams, current = [], RTPS_MESSAGE_HEADER
    for s in submessages:
        if current + s > MAX_MESSAGE_SIZE and current > RTPS_MESSAGE_HEADER:
            datagrams.append(current)
            current = RTPS_MESSAGE_HEADER
        current += s
    datagrams.append(current)
    total = 0
    per_packet = MTU - IP_HEADER
    for d in datagrams:
        packets = math.ceil((UDP_HEADER + d) / per_packet)
        total += UDP_HEADER + d + packets * (IP_HEADER + framing)
    return total


def wire_batch_bytes(fl: list[Flow], framing: int = ETHERNET_FRAMING) -> int:
    """``batch_bytes`` with every message's headers (``on_the_wire``)."""
    return sum(f.copies * f.count * on_the_wire(f.size, framing) for f in fl if f.per != "run")


def training_flows(mode: Learning | str, N: int, T: int, R: int, K: int,
                   clock_every: int = CLOCK_EVERY) -> list[list[Flow]]:
    """The flows of every batch of a training: K batches of ``N + 1`` rollouts, then the
    final batch of the mean policy alone (``B = 1``), as ``runner.Trainer`` asks for them.
    """
    return [flows(mode, N, T, R, clock_every)] * K + [flows(mode, 0, T, R, clock_every)]


def sent_by(batches: list[list[Flow]], sender: str, framing: int = ETHERNET_FRAMING) -> int:
    """Estimated bytes on the wire that ``sender`` (a ``Flow.sender``) sends in ``batches``."""
    return sum(f.copies * f.count * on_the_wire(f.size, framing)
               for fl in batches for f in fl if f.sender == sender)


# ----- the report -------------------------------------------------------------------------------
def report(N: int = 100, T: int = 1000, R: int = 3, K: int = 50, step_ms: float = 2.0,
           clock_every: int = CLOCK_EVERY) -> str:
    """A Markdown report of both modes at these sizes (default: the paper's, three robots).

    ``step_ms`` is the lockstep time per step used to turn bytes per batch into a rate.
    """
    lines = [f"N = {N} (B = {N + 1}), T = {T}, R = {R}, K = {K} ({K + 1} batches), "
             f"{step_ms:g} ms per step; bytes are CDR (serialised) sizes", ""]
    lines += ["| mode | topic | from → to | message | copies × count | per batch |",
              "| --- | --- | --- | --- | --- | --- |"]
    summary = []
    for mode in Learning:
        fl = flows(mode, N, T, R, clock_every)
        for f in fl:
            where = {"step": "steps", "batch": "per batch", "run": "per training"}[f.per]
            lines.append(f"| {mode} | `{f.topic}` | {f.sender} → {f.receivers} | "
                         f"{_fmt(f.size)} | {f.copies} × {f.count} ({where}) | "
                         f"{_fmt(f.bytes)}{' (once)' if f.per == 'run' else ''} |")
        step = step_bytes(fl)
        per_batch, wire = batch_bytes(fl), wire_batch_bytes(fl)
        seconds = T * step_ms / 1000.0
        run = sum(batch_bytes(b) for b in training_flows(mode, N, T, R, K, clock_every)) \
            + sum(f.bytes for f in fl if f.per == "run")
        summary.append(f"| {mode} | {_fmt(step)} | {_fmt(per_batch)} | {_fmt(wire)} | "
                       f"{8 * wire / seconds / 1e6:.0f} Mbit/s | {_fmt(run)} |")
    lines += ["", "| mode | lockstep per step | per batch | per batch on the wire (est.) | "
              f"rate at {step_ms:g} ms/step | per training |",
              "| --- | --- | --- | --- | --- | --- |"] + summary
    return "\n".join(lines)


def _fmt(b: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= scale:
            return f"{b / scale:.{2 if b < 10 * scale else 1}f} {unit}"
    return f"{int(b)} B"

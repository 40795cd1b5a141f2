"""What the three nodes share: QoS profiles, message conversion, checked parameters,
namespaces of shards, and the executor they spin in.

The protocol itself (headers, payloads) is ``stl_pi2_ros.graph.protocol`` and its rules
``stl_pi2_ros.graph.lockstep``, without rclpy; this module only converts encoded headers and
payloads to and from ``std_msgs/Float64MultiArray`` and gives the nodes their common rclpy
plumbing.
"""

from __future__ import annotations

import array
import math
from typing import Any, Callable, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.parameter import Parameter
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from ..scenario import load_scenario
from ..scenario.files import config_dir, default_scenario, resolve_scenario
from ..errors import ConfigError
from ..graph.protocol import ProtocolError
from ..graph.protocol import decode as decode_flat

# ----- QoS -----------------------------------------------------------------------------------
#: Lockstep data (states, commands): reliable, volatile, enough depth for a burst.
LOCKSTEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
#: Batch specs and feedforwards: the latest one, also for a late-joining subscriber.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Whole trajectories (large): reliable, volatile, two in flight at most.
TRAJECTORY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
#: /clock: reliable depth 1, which matches rclpy's best-effort TimeSource subscriber too.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: Status events, progress, display topics.
EVENTS_QOS = LOCKSTEP_QOS


def quiet_publisher(node, msg_type, topic: str, qos):
    """``create_publisher`` without rclpy's default QoS-event handlers.

    By default every publisher and subscription adds two event handlers (incompatible QoS,
    incompatible type) to the executor's wait set, and the executor rebuilds that set at every
    spin, which is most of the per-message cost of a lockstep node. A peer with incompatible
    QoS still gets the warning from its own handlers (``ros2 topic echo`` does).
    """
    return node.create_publisher(
        msg_type, topic, qos,
        event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))


def quiet_subscription(node, msg_type, topic: str, callback, qos):
    """``create_subscription`` without the default QoS-event handlers (see above)."""
    return node.create_subscription(
        msg_type, topic, callback, qos,
        event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))


def steady_clock() -> Clock:
    """A wall clock for timeouts; it runs even when sim time stands still."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def stamp(ns: int) -> TimeMsg:
    """``builtin_interfaces/Time`` of integer nanoseconds (>= 0)."""
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def sim_ns(seconds: float) -> int:
    """Nanoseconds of a sim time in seconds, rounded like ``recording.stamp_ns``."""
    return int(round(seconds * 1e9))


# ----- Float64MultiArray ---------------------------------------------------------------------
_DIMS_CACHE: dict[tuple, list] = {}


def _dim_list(dims: tuple) -> list:
    got = _DIMS_CACHE.get(dims)
    if got is None:
        got = [MultiArrayDimension(label=lab, size=size, stride=stride)
               for lab, size, stride in dims]
        if len(_DIMS_CACHE) < 256:
            _DIMS_CACHE[dims] = got
    return got


#: the layout last written into each reused message (by id: nodes keep theirs for life)
_LAYOUT_OF: dict[int, tuple] = {}


def to_msg(dims: tuple, flat: np.ndarray, offset: int, msg: Float64MultiArray | None = None):
    """A ``Float64MultiArray`` of ``protocol.encode``'s output (reusing ``msg`` if given).

    ``data`` is set from an ``array.array('d')`` filled from the array's buffer (one memcpy,
    like ``array.array('d', flat.tobytes())`` without the intermediate bytes); assigning a
    numpy array would convert element by element.
    """
    if msg is None:
        msg = Float64MultiArray()
        msg.layout.dim = _dim_list(dims)
        msg.layout.data_offset = offset
    elif (_LAYOUT_OF.get(id(msg)) != (dims, offset)     # a reused message keeps its layout
          or msg.layout.data_offset != offset):       # (a new one at an old address: reset)
        msg.layout.dim = _dim_list(dims)
        msg.layout.data_offset = offset
        _LAYOUT_OF[id(msg)] = (dims, offset)
    data = array.array("d")
    data.frombytes(np.ascontiguousarray(flat, dtype=np.float64).data.cast("B"))
    msg.data = data
    return msg


def from_msg(cls, msg: Float64MultiArray):
    """``(header, payload view)`` of a received message that should carry a ``cls`` header;
    the view shares ``msg.data``.

    Raises ``protocol.ProtocolError`` for a message that does not follow the protocol.
    """
    flat = np.frombuffer(msg.data, dtype=np.float64)
    dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
    return decode_flat(cls, flat, msg.layout.data_offset, dims)


def decode(cls, msg):
    """``from_msg`` that returns ``(None, reason)`` for a message that does not follow it."""
    try:
        return from_msg(cls, msg)
    except ProtocolError as e:
        return None, str(e)


# ----- namespaces and shards -----------------------------------------------------------------
def shard_of(namespace: str, robot: str | None = None) -> str:
    """The shard prefix of a node's namespace: ``''`` or ``/shard_k``.

    A simulator in ``/shard_1`` has the prefix ``/shard_1``; a controller in
    ``/shard_1/robot2`` (its robot the last part) too; one in ``/robot2`` has none.
    """
    ns = namespace.rstrip("/")
    if robot is not None and ns.split("/")[-1] == robot:
        ns = ns[: -len(robot) - 1]
    return ns


# ----- executors -----------------------------------------------------------------------------
#: Values of every node's ``executor`` parameter; the first is the default.
EXECUTORS = ("events", "single")


def make_executor(kind: str, context=None, logger=None):
    """The executor a node spins in: ``'events'`` (``rclpy.experimental.EventsExecutor``,
    where this rclpy has it; else the single-threaded one, with a warning) or ``'single'``.
    """
    from rclpy.executors import SingleThreadedExecutor
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context)
        except ImportError:
            if logger is not None:
                logger.warning("executor = 'events': this rclpy has no "
                               "rclpy.experimental.EventsExecutor; using the "
                               "SingleThreadedExecutor")
    return SingleThreadedExecutor(context=context)


def spin_while(executor, context, go_on: Callable[[], bool], period: float = 0.25) -> None:
    """Spin ``executor`` while ``go_on()`` and the context is up.

    In short waits rather than ``executor.spin()``: rclpy 7.1.11's EventsExecutor sometimes
    sleeps through the shutdown that SIGINT triggers (seen: a controller left waiting in the
    C++ event queue for minutes), so the loop looks at the context at least every
    ``period`` seconds. A waiting ``spin_once`` returns as soon as an event arrives, so the
    lockstep does not wait for the period.
    """
    while go_on() and context.ok():
        executor.spin_once(timeout_sec=period)


def declare_executor(params: "CheckedParameters") -> str:
    """Declare the read-only ``executor`` parameter every node has."""
    return params.declare(
        "executor", EXECUTORS[0], f"Executor the node spins in when run as a process: "
        f"{' or '.join(EXECUTORS)} (events: rclpy.experimental.EventsExecutor, falling back to "
        f"the SingleThreadedExecutor where absent)",
        check=one_of(EXECUTORS))


# ----- scenarios -----------------------------------------------------------------------------
# config_dir, default_scenario and resolve_scenario: stl_pi2_ros.scenario.files (no rclpy; the
# launch files resolve their file arguments there too)


class ScenarioCache:
    """Loads scenario files once (the parameter check and the node use the same object)."""

    def __init__(self):
        self._loaded: dict[str, Any] = {}

    def check(self, value) -> str | None:
        try:
            self.get(value)
        except (ConfigError, OSError) as e:
            return str(e)
        return None

    def get(self, value):
        got = self._loaded.get(value)
        if got is None:
            got = load_scenario(resolve_scenario(value))
            self._loaded[value] = got
        return got


def declare_scenario(params: "CheckedParameters"):
    """Declare the read-only ``scenario`` parameter every node has; return ``(path, Scenario)``."""
    scenarios = ScenarioCache()
    path = params.declare(
        "scenario", default_scenario(),
        "Scenario YAML: a path, or a file name in the package's config/ (the same file for "
        "the simulator, the controllers and the learner)", check=scenarios.check)
    return path, scenarios.get(path)


# ----- parameters ----------------------------------------------------------------------------
Check = Callable[[Any], "str | None"]

#: The largest ``int64``: an integer range without an upper bound ends here.
INT_MAX = 2 ** 63 - 1


class Range(NamedTuple):
    """Inclusive bounds of a numeric parameter, ``lo <= value <= hi`` (``hi`` None: none).

    ``CheckedParameters.declare`` puts it in the descriptor as an ``IntegerRange`` (an int
    default) or a ``FloatingPointRange`` (a float default), which is what ``ros2 param
    describe`` shows and what rclpy enforces, at declaration and at every set.
    """

    lo: float
    hi: float | None = None

    def descriptor_fields(self, default) -> dict:
        """``{'integer_range': [...]}`` or ``{'floating_point_range': [...]}`` for ``default``."""
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"a range needs an int or float default, not {default!r}")
        if isinstance(default, int):
            return {"integer_range": [IntegerRange(
                from_value=int(self.lo), to_value=INT_MAX if self.hi is None else int(self.hi),
                step=1)]}
        return {"floating_point_range": [FloatingPointRange(
            from_value=float(self.lo), to_value=math.inf if self.hi is None else float(self.hi),
            step=0.0)]}

    def text(self) -> str:
        """Return the bounds as ``additional_constraints`` shows them (integers in full)."""
        def show(v):
            return str(v) if isinstance(v, int) else f"{v:g}"
        return f">= {show(self.lo)}" if self.hi is None else \
            f"in [{show(self.lo)}, {show(self.hi)}]"


#: Wall-clock seconds of a timeout: at least a millisecond (the learner ticks every 20 ms).
SECONDS = Range(1e-3)


class CheckedParameters:
    """Declares parameters whose values are checked, at startup and whenever they are set.

    Numeric bounds are ``Range``s in the descriptors (rclpy enforces them and ``ros2 param
    describe`` shows them); other rules (a choice of strings, a scenario file that loads) are
    ``check`` callbacks. The on-set callback is registered *before* anything is declared,
    because rclpy runs it at declaration too: a bad value from a params file or
    ``parameter_overrides`` then makes ``declare`` raise ``InvalidParameterValueException``
    with the reason, and a bad value set later is refused with
    ``SetParametersResult(successful=False, reason=...)``.

    Parameters
    ----------
    node : rclpy.node.Node
    """

    def __init__(self, node):
        self.node = node
        self._checks: dict[str, Check | None] = {}
        self._apply: dict[str, Callable[[Any], None]] = {}
        #: names of the parameters ``declare_given`` found given explicitly
        self.given: set[str] = set()
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def _descriptor(self, default, description: str, read_only: bool,
                    bounds: Range | None) -> ParameterDescriptor:
        constraints = "read-only" if read_only else "may be changed at run time"
        fields = {}
        if bounds is not None:
            fields = bounds.descriptor_fields(default)
            constraints = f"{bounds.text()}; {constraints}"
        return ParameterDescriptor(description=description, read_only=read_only,
                                   additional_constraints=constraints, **fields)

    def declare(self, name: str, default, description: str, *, read_only: bool = True,
                check: Check | None = None, apply: Callable[[Any], None] | None = None,
                bounds: Range | None = None):
        """Declare ``name`` (typed by ``default``) and return its value.

        ``bounds`` is the value's ``Range``; ``check(value)`` returns None if the value is
        fine, else the reason; ``apply(value)`` is called after every successful set (a
        dynamic parameter's effect).

        A parameter declared before (a managed node configured again after ``cleanup``) is
        not declared twice: its current value is checked again and returned (a bad one raises
        ``ValueError`` naming it).
        """
        if self.node.has_parameter(name) and name in self._checks:
            value = self.node.get_parameter(name).value
            reason = check(value) if check is not None else None
            if reason:
                raise ValueError(f"{name} = {value!r}: {reason}")
            return value
        self._checks[name] = check
        if apply is not None:
            self._apply[name] = apply
        p = self.node.declare_parameter(
            name, default, self._descriptor(default, description, read_only, bounds))
        return p.value

    def declare_given(self, name: str, default, description: str, *,
                      check: Check | None = None, bounds: Range | None = None):
        """A read-only parameter whose default stands for another source (the scenario's
        value): return its value, and add ``name`` to ``given`` if it was given explicitly
        (a params file, ``-p``, a launch argument, ``parameter_overrides``).

        With rclpy's public API only: the parameter is first declared statically typed
        without a default, which leaves it unset unless an override exists, then undeclared
        and declared again with ``default`` (an override still wins), so that ``ros2 param
        get`` shows the value in use.
        """
        if self.node.has_parameter(name) and name in self._checks:     # configured again
            return self.declare(name, default, description, check=check, bounds=bounds)
        self._checks[name] = check
        kind = Parameter.Type.from_parameter_value(default)
        probe = self.node.declare_parameter(
            name, kind, self._descriptor(default, description, False, bounds))
        if probe.type_ != Parameter.Type.NOT_SET:
            self.given.add(name)
        self.node.undeclare_parameter(name)
        return self.declare(name, default, description, check=check, bounds=bounds)

    def _on_set(self, params) -> SetParametersResult:
        for p in params:
            check = self._checks.get(p.name)
            if check is None or p.type_ == Parameter.Type.NOT_SET:
                continue
            reason = check(p.value)
            if reason:
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} = {p.value!r}: {reason}")
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        for p in params:
            apply = self._apply.get(p.name)
            if apply is not None and p.type_ != Parameter.Type.NOT_SET:
                apply(p.value)


def one_of(choices) -> Check:
    """A check that the value is one of ``choices`` (strings)."""
    choices = list(choices)

    def check(value):
        return None if value in choices else f"expected one of {choices}"
    return check


def report_refusal(name: str, exc: Exception) -> None:
    """How ``main()`` reports a node that refused its parameters at startup."""
    import rclpy.logging
    from rclpy.exceptions import InvalidParameterTypeException
    hint = (" (write doubles with a decimal point, e.g. 5.0)"
            if isinstance(exc, InvalidParameterTypeException) else "")
    rclpy.logging.get_logger(name).fatal(f"refusing to start: {exc}{hint}")


def ignore_further_interrupts() -> None:
    """Ignore SIGINT from here on: the node is already shutting down.

    A terminal's Ctrl-C and ``ros2 launch`` (or GNU ``timeout``) can each send one SIGINT;
    the second used to land inside ``destroy_node`` (a traceback, exit -2) or, in the
    learner, inside the last writes of the run directory.
    """
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def spin_node(name: str, factory, args=None) -> int:
    """``main()`` of a node that spins until shut down, as in the Jazzy demos.

    Returns 0, or 2 when the node refused its parameters at startup.
    """
    return spin_nodes(name, [factory], args)


def spin_nodes(name: str, factories, args=None) -> int:
    """``spin_node`` for several nodes in one process and one executor (the first node's
    ``executor`` kind): ``controllers``, several robots' controllers per process.

    Returns 0, or 2 when a node refused its parameters at startup (the others are destroyed).
    """
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    rclpy.init(args=args)
    nodes = []
    try:
        for factory in factories:
            nodes.append(factory())
    except (ParameterException, ValueError) as e:
        report_refusal(name, e)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        return 2
    first = nodes[0]
    executor = make_executor(first.get_parameter("executor").value, logger=first.get_logger())
    try:
        for node in nodes:
            executor.add_node(node)
        spin_while(executor, first.context, lambda: True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ignore_further_interrupts()
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


__all__ = ["spin_node", "spin_nodes", "spin_while", "ignore_further_interrupts",
           "declare_scenario", "declare_executor", "make_executor", "EXECUTORS",
           "shard_of", "LOCKSTEP_QOS", "LATCHED_QOS", "TRAJECTORY_QOS", "CLOCK_QOS", "EVENTS_QOS",
           "quiet_publisher", "quiet_subscription", "steady_clock", "stamp", "sim_ns",
           "to_msg", "from_msg", "decode", "config_dir", "default_scenario",
           "resolve_scenario", "ScenarioCache", "CheckedParameters", "Range", "SECONDS", "INT_MAX",
           "one_of",
           "report_refusal", "Float64MultiArray"]

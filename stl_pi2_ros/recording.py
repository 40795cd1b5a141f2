"""Episode recording to ROS 2 (Jazzy) MCAP files, and reading them back.

One *episode* is the recorded mean-policy rollout of one PI^2 iteration: the
states, the commands, the per-subtask robustness ``rho_psi_i(t)`` with the
prescribed-performance funnel ``gamma_i(t) <= rho_psi_i(t) <= rho_max_i``,
and optionally the iteration's sampled rollouts.  It is written as a single
``.mcap`` file that ``ros2 bag info`` / ``ros2 bag play`` (Jazzy), Foxglove,
the ``mcap`` Python reader and ``rosbags`` all read without a
``metadata.yaml``.  This module never imports ROS.

Symbols
-------
==============  =======================  ==========================================
symbol          code                     meaning
==============  =======================  ==========================================
``R``           ``len(robot_names)``     number of robots
``n = 2 R``     ``x.shape[-1]``          state dimension; robot ``i`` is ``x[..., 2i:2i+2]``
``T``           ``u.shape[0]``           number of steps; ``T + 1`` samples
``k``           ``k``                    sample index, time ``t_k = k dt``
``dt``          ``Episode.dt``           seconds per step
``M``           ``len(subtask_labels)``  number of subtasks ``phi_1..phi_M``
``N``           ``samples_x.shape[0]``   number of sampled rollouts
``rho_psi_i``   ``rho_psi[:, i]``        robustness of subtask ``i``'s non-temporal formula
``gamma_i``     ``gamma[:, i]``          lower funnel edge
``rho_max_i``   ``rho_max[i]``           upper funnel edge
==============  =======================  ==========================================

File layout
-----------
All messages use ``frame_id = 'world'``; ``header.stamp == log_time ==
publish_time`` is the *sim* time of the sample, ``t_k = round(k dt 1e9)`` ns
(computed per ``k``, never accumulated).  QoS profiles are stored per channel
in the ``offered_qos_profiles`` metadata (rosbag2 Jazzy, version-9 YAML) and
the RIHS01 type hash under ``topic_type_hash``.

=====================  ==================================  ========================  =======
topic                  type                                published at              QoS
=====================  ==================================  ========================  =======
/episode/info          std_msgs/msg/String (JSON)          t = 0, once               latched
/scene                 visualization_msgs/msg/MarkerArray  t = 0, once               latched
/scene/samples         visualization_msgs/msg/MarkerArray  t = 0, once (samples)     latched
/<robot>/pose          geometry_msgs/msg/PoseStamped       k = 0..T                  stream
/<robot>/cmd_vel       geometry_msgs/msg/TwistStamped      k = 0..T-1                stream
/<robot>/path          nav_msgs/msg/Path                   k % path_stride == 0, T   stream
/stl/robustness        std_msgs/msg/Float64MultiArray      k = 0..T                  stream
/stl/phi<i>/funnel     geometry_msgs/msg/Vector3Stamped    k = 0..T  (i = 1..M)      stream
/samples/<robot>       nav_msgs/msg/Path                   t = 0, N messages         stream
=====================  ==================================  ========================  =======

QoS *stream*: RELIABLE, VOLATILE, KEEP_LAST depth 10; *latched*: RELIABLE,
TRANSIENT_LOCAL, KEEP_LAST depth 1; both with liveliness AUTOMATIC and
infinite deadline, lifespan and liveliness lease duration.

* ``/<robot>/pose``: position ``(x, y, 0)``; orientation is the yaw of the
  robot's command ``u_k`` (heading along the commanded velocity), held from
  the previous step when ``|u_k| < 1e-12`` or at ``k = T`` (no command);
  identity before any non-zero command.
* ``/<robot>/path``: the path so far (the ``/<robot>/pose`` messages
  ``0..k``).  To keep the file bounded, a path longer than
  ``path_max_poses`` poses is decimated with the smallest integer stride
  that fits, always keeping pose ``k`` (so a path has at most
  ``path_max_poses + 1`` poses).
* ``/stl/robustness``: ``data = rho_psi(t_k)`` (``M`` values), layout with one
  dimension labelled ``'subtask'``.
* ``/stl/phi<i>/funnel`` (``i = 1..M``): ``vector.x = rho_psi_i``,
  ``vector.y = gamma_i``, ``vector.z = rho_max_i``.
* ``/samples/<robot>``: one Path per sampled rollout ``j`` (MCAP
  ``sequence = j``), header stamp ``0``; its poses carry the stamps of the
  sample times :func:`sample_indices` ``(T, sample_stride)`` (every
  ``sample_stride``-th sample plus the last one), identity orientation.
* ``/scene``: CYLINDER markers (height 0.02 m) for the discs -- goal green,
  obstacle red, region blue --, TEXT_VIEW_FACING labels of the discs and of
  the robots at their start positions, and a LINE_LIST of the formation
  links between the robots' *start* positions (omitted if no step was
  recorded).
* ``/episode/info``: JSON ``{"format", "dt", "metadata", "scene"}``; the same
  content is also written as the MCAP metadata record ``'episode'`` (string
  values: ``format``, ``dt``, and ``metadata`` / ``scene`` as JSON).
* ``/scene`` is written when the first step arrives (it needs the start
  positions), or at close if no step was written; log time 0 either way.

Robustness to interruption: :class:`EpisodeWriter` finishes the file (last
chunk, summary, index) in ``__exit__``/``close`` for any exception including
``KeyboardInterrupt`` and ``SystemExit``; SIGINT/SIGTERM are deferred while a
step is written, so an interrupted file holds only whole steps.  Call
:func:`install_sigterm_handler` once in the main thread of a CLI or node so
SIGTERM raises ``SystemExit``.  SIGKILL cannot be handled (the unfinished
last chunk is lost).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any, Iterator, Mapping

import numpy as np

__all__ = [
    "Disc",
    "Scene",
    "Episode",
    "EpisodeWriter",
    "write_episode",
    "read_episode",
    "inspect",
    "format_inspection",
    "inspect_main",
    "should_record",
    "episode_path",
    "sample_indices",
    "stamp_ns",
    "install_sigterm_handler",
    "qos_profiles_yaml",
    "TOPIC_TYPES",
    "FORMAT",
]

#: Identifier of the episode file format, stored in ``/episode/info``.
FORMAT = "stl_pi2_ros.episode/1"
#: Frame of every message.
FRAME_ID = "world"
#: ``RMW_DURATION_INFINITE`` as rosbag2 writes it (sec, nsec).
_INFINITE = (9223372036, 854775807)
_NS = 1_000_000_000

_DISC_KINDS = ("goal", "obstacle", "region")
_DISC_RGBA = {
    "goal": (0.10, 0.70, 0.20, 0.45),
    "obstacle": (0.85, 0.10, 0.10, 0.60),
    "region": (0.20, 0.40, 0.90, 0.30),
}
_DISC_HEIGHT = 0.02

T_POSE = "geometry_msgs/msg/PoseStamped"
T_TWIST = "geometry_msgs/msg/TwistStamped"
T_VEC3 = "geometry_msgs/msg/Vector3Stamped"
T_PATH = "nav_msgs/msg/Path"
T_F64A = "std_msgs/msg/Float64MultiArray"
T_STRING = "std_msgs/msg/String"
T_MARKERS = "visualization_msgs/msg/MarkerArray"

#: Message type of each topic pattern.
TOPIC_TYPES = {
    "/<robot>/pose": T_POSE,
    "/<robot>/path": T_PATH,
    "/<robot>/cmd_vel": T_TWIST,
    "/stl/robustness": T_F64A,
    "/stl/phi<i>/funnel": T_VEC3,
    "/samples/<robot>": T_PATH,
    "/scene": T_MARKERS,
    "/episode/info": T_STRING,
}


# --------------------------------------------------------------------------
# data contract
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Disc:
    """A circle drawn in the scene.

    Parameters
    ----------
    center : tuple of float
        ``(x, y)`` centre [m].
    radius : float
        Radius [m], positive.
    kind : str
        ``'goal'``, ``'obstacle'`` or ``'region'``.
    label : str
        Text shown next to the disc.
    """

    center: tuple[float, float]
    radius: float
    kind: str
    label: str

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in np.asarray(self.center, dtype=float).reshape(-1))
        if len(c) != 2:
            raise ValueError(f"Disc.center must have 2 coordinates, got {self.center!r}")
        r = float(self.radius)
        if not (r > 0.0 and math.isfinite(r)):
            raise ValueError(f"Disc.radius must be positive and finite, got {self.radius!r}")
        if self.kind not in _DISC_KINDS:
            raise ValueError(f"Disc.kind must be one of {_DISC_KINDS}, got {self.kind!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)
        object.__setattr__(self, "label", str(self.label))


@dataclass(frozen=True)
class Scene:
    """Static description of a scenario used for drawing.

    Parameters
    ----------
    robot_names : tuple of str
        Robot names, used as topic namespaces; robot ``i``'s position is
        ``x[..., 2i:2i+2]``.
    discs : tuple of Disc
        Goal, obstacle and region circles.
    links : tuple of tuple of int
        Formation links between robot indices.
    subtask_labels : tuple of str
        STL string of each subtask ``phi_1..phi_M``.
    task_label : str
        STL string of the whole task.
    """

    robot_names: tuple[str, ...]
    discs: tuple[Disc, ...]
    links: tuple[tuple[int, int], ...]
    subtask_labels: tuple[str, ...]
    task_label: str

    def __post_init__(self) -> None:
        names = tuple(str(r) for r in self.robot_names)
        if not names:
            raise ValueError("Scene.robot_names must not be empty")
        for name in names:
            if not _is_ros_token(name):
                raise ValueError(
                    f"robot name {name!r} is not a valid ROS name token "
                    "(letters, digits, '_', not starting with a digit)"
                )
        if len(set(names)) != len(names):
            raise ValueError(f"Scene.robot_names must be unique, got {names!r}")
        discs = tuple(self.discs)
        for d in discs:
            if not isinstance(d, Disc):
                raise ValueError(f"Scene.discs must hold Disc objects, got {type(d).__name__}")
        links = []
        for link in self.links:
            a, b = (int(v) for v in link)
            if not (0 <= a < len(names) and 0 <= b < len(names)) or a == b:
                raise ValueError(f"Scene.links entry {link!r} is not a pair of distinct robot indices")
            links.append((a, b))
        object.__setattr__(self, "robot_names", names)
        object.__setattr__(self, "discs", discs)
        object.__setattr__(self, "links", tuple(links))
        object.__setattr__(self, "subtask_labels", tuple(str(s) for s in self.subtask_labels))
        object.__setattr__(self, "task_label", str(self.task_label))

    @property
    def n_robots(self) -> int:
        """Number of robots ``R``."""
        return len(self.robot_names)

    @property
    def n_subtasks(self) -> int:
        """Number of subtasks ``M``."""
        return len(self.subtask_labels)

    def to_dict(self) -> dict:
        """JSON-serialisable representation (inverse of :meth:`from_dict`)."""
        return {
            "robot_names": list(self.robot_names),
            "discs": [
                {"center": list(d.center), "radius": d.radius, "kind": d.kind, "label": d.label}
                for d in self.discs
            ],
            "links": [list(link) for link in self.links],
            "subtask_labels": list(self.subtask_labels),
            "task_label": self.task_label,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Scene":
        """Build a scene from :meth:`to_dict` output."""
        return cls(
            robot_names=tuple(data["robot_names"]),
            discs=tuple(
                Disc(tuple(d["center"]), d["radius"], d["kind"], d.get("label", ""))
                for d in data.get("discs", ())
            ),
            links=tuple(tuple(link) for link in data.get("links", ())),
            subtask_labels=tuple(data.get("subtask_labels", ())),
            task_label=data.get("task_label", ""),
        )


@dataclass(frozen=True)
class Episode:
    """One recorded rollout (arrays are ``float64``).

    Parameters
    ----------
    dt : float
        Seconds per step.
    x : numpy.ndarray, shape (T+1, n)
        States of the recorded (mean-policy) rollout, ``n = 2 R``.
    u : numpy.ndarray, shape (T, n)
        Commands applied at steps ``0..T-1``.
    rho_psi : numpy.ndarray, shape (T+1, M)
        Per-time robustness of each subtask's non-temporal formula.
    gamma : numpy.ndarray, shape (T+1, M)
        Lower funnel edge.
    rho_max : numpy.ndarray, shape (M,)
        Upper funnel edge.
    samples_x : numpy.ndarray, shape (N, T_s, n), or None
        The iteration's sampled rollouts (``T_s = T + 1`` when written; after
        :func:`read_episode` the time axis is :func:`sample_indices`).
    metadata : dict
        JSON-serialisable: scenario, stl, seed, iteration, cost, robustness,
        lam, base_law, version, ...
    """

    dt: float
    x: np.ndarray
    u: np.ndarray
    rho_psi: np.ndarray
    gamma: np.ndarray
    rho_max: np.ndarray
    samples_x: np.ndarray | None
    metadata: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of steps ``T``."""
        return int(np.shape(self.x)[0]) - 1

    @property
    def t(self) -> np.ndarray:
        """Sample times ``k dt`` [s], shape ``(T+1,)``."""
        return np.arange(np.shape(self.x)[0]) * float(self.dt)


def _is_ros_token(name: str) -> bool:
    return (bool(name) and name.isascii() and not name[0].isdigit()
            and all(c.isalnum() or c == "_" for c in name))


# --------------------------------------------------------------------------
# policy and naming
# --------------------------------------------------------------------------
def should_record(iteration: int, total_iterations: int, every: int = 10) -> bool:
    """Whether the policy of iteration ``iteration`` is recorded.

    Iterations are numbered like the training history: ``0`` is the initial
    policy (the base law alone, ``theta = 0``) and ``total_iterations = K`` is
    the final policy after ``K`` PI^2 updates, so there are ``K + 1``
    candidates ``0..K``.  Iterations ``0`` and ``K`` are always recorded, plus
    every ``every``-th one (``iteration % every == 0``).  ``every = 0``
    records only the first and the final iteration, ``every = 1`` all.

    Parameters
    ----------
    iteration : int
        ``0 <= iteration <= total_iterations``.
    total_iterations : int
        Number of PI^2 updates ``K >= 0`` (index of the final iteration).
    every : int, optional
        Recording period, ``>= 0`` (default 10).

    Returns
    -------
    bool

    Raises
    ------
    ValueError
        If an argument is not an integer or out of range.

    Examples
    --------
    >>> [k for k in range(51) if should_record(k, 50, 10)]
    [0, 10, 20, 30, 40, 50]
    >>> [k for k in range(8) if should_record(k, 7, 3)]
    [0, 3, 6, 7]
    """
    iteration = _as_int(iteration, "iteration")
    total_iterations = _as_int(total_iterations, "total_iterations")
    every = _as_int(every, "every")
    if total_iterations < 0:
        raise ValueError(f"total_iterations must be >= 0, got {total_iterations}")
    if not 0 <= iteration <= total_iterations:
        raise ValueError(f"iteration must be in [0, {total_iterations}], got {iteration}")
    if every < 0:
        raise ValueError(f"every must be >= 0, got {every}")
    if iteration == 0 or iteration == total_iterations:
        return True
    return every > 0 and iteration % every == 0


def episode_path(run_dir: str | os.PathLike, iteration: int) -> FsPath:
    """Path of iteration ``iteration``'s episode: ``run_dir/episodes/iter_{k:03d}.mcap``.

    Raises
    ------
    ValueError
        If ``iteration`` is negative or not an integer.
    """
    iteration = _as_int(iteration, "iteration")
    if iteration < 0:
        raise ValueError(f"iteration must be >= 0, got {iteration}")
    return FsPath(run_dir) / "episodes" / f"iter_{iteration:03d}.mcap"


def _as_int(value: Any, name: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(value)


def stamp_ns(k: int, dt: float) -> int:
    """Sim time of sample ``k`` in integer nanoseconds, ``round(k dt 1e9)``."""
    return int(round(int(k) * float(dt) * 1e9))


def sample_indices(n_steps: int, stride: int) -> np.ndarray:
    """Time indices kept for a sample rollout: ``0, s, 2s, ...`` plus ``n_steps``.

    Parameters
    ----------
    n_steps : int
        Number of steps ``T`` (``T + 1`` samples).
    stride : int
        Subsampling stride ``s >= 1``.

    Returns
    -------
    numpy.ndarray of int
    """
    n_steps, stride = _as_int(n_steps, "n_steps"), _as_int(stride, "stride")
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    idx = np.arange(0, n_steps + 1, stride)
    if idx[-1] != n_steps:
        idx = np.append(idx, n_steps)
    return idx


def _decimate(n: int, max_poses: int) -> range | list[int]:
    """Indices of ``0..n-1`` kept in a path of at most ``max_poses + 1`` poses."""
    if n <= max_poses:
        return range(n)
    s = -(-n // max_poses)
    idx = list(range(0, n, s))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    return idx


# --------------------------------------------------------------------------
# signals
# --------------------------------------------------------------------------
def _sigterm_to_exit(signum, frame):  # noqa: ARG001
    raise SystemExit(128 + signal.SIGTERM)


def install_sigterm_handler() -> Any:
    """Make SIGTERM raise ``SystemExit(143)`` so ``finally`` blocks run.

    Must be called from the main thread (a no-op elsewhere).  Idempotent.

    Returns
    -------
    previous handler, or None when not in the main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _sigterm_to_exit)


@contextlib.contextmanager
def _deferred_signals() -> Iterator[None]:
    """Block SIGINT/SIGTERM in this thread; pending ones fire on exit."""
    mask = getattr(signal, "pthread_sigmask", None)
    if mask is None:  # pragma: no cover - non-POSIX
        yield
        return
    old = mask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        mask(signal.SIG_SETMASK, old)


# --------------------------------------------------------------------------
# QoS and typestore
# --------------------------------------------------------------------------
def qos_profiles_yaml(
    *,
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
) -> str:
    """``offered_qos_profiles`` channel metadata as rosbag2 Jazzy writes it.

    rosbag2 (Jazzy, bag version 9) serialises the offered profiles with
    ``YAML::Dump`` of a sequence of maps with string policy names; durations
    are ``RMW_DURATION_INFINITE`` as reported for a default publisher.

    Parameters
    ----------
    reliability : {'reliable', 'best_effort'}
    durability : {'volatile', 'transient_local'}
    history : {'keep_last', 'keep_all'}
    depth : int

    Returns
    -------
    str
        A one-profile YAML sequence.
    """
    if reliability not in ("reliable", "best_effort"):
        raise ValueError(f"unknown reliability {reliability!r}")
    if durability not in ("volatile", "transient_local"):
        raise ValueError(f"unknown durability {durability!r}")
    if history not in ("keep_last", "keep_all"):
        raise ValueError(f"unknown history {history!r}")
    sec, nsec = _INFINITE
    inf = f"\n    sec: {sec}\n    nsec: {nsec}"
    return (
        f"- history: {history}\n"
        f"  depth: {int(depth)}\n"
        f"  reliability: {reliability}\n"
        f"  durability: {durability}\n"
        f"  deadline:{inf}\n"
        f"  lifespan:{inf}\n"
        f"  liveliness: automatic\n"
        f"  liveliness_lease_duration:{inf}\n"
        f"  avoid_ros_namespace_conventions: false"
    )


QOS_STREAM = qos_profiles_yaml(depth=10)
QOS_LATCHED = qos_profiles_yaml(durability="transient_local", depth=1)

_TYPESTORE = None


def _typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def _library_string() -> str:
    from importlib import metadata as md

    try:
        ver = md.version("stl_pi2_ros")
    except md.PackageNotFoundError:
        try:
            from . import __version__ as ver  # type: ignore[attr-defined]
        except ImportError:
            ver = "unknown"
    parts = [f"stl_pi2_ros {ver}"]
    for dist in ("mcap", "rosbags"):
        try:
            parts.append(f"{dist} {md.version(dist)}")
        except md.PackageNotFoundError:  # pragma: no cover
            pass
    return parts[0] + " (" + ", ".join(parts[1:]) + ")"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"metadata value of type {type(obj).__name__} is not JSON-serialisable")


def _dumps(obj: Any) -> str:
    try:
        return json.dumps(obj, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"episode metadata must be JSON-serialisable: {exc}") from None


class _Msgs:
    """Builders of rosbags Jazzy message objects."""

    def __init__(self) -> None:
        ts = _typestore()
        t = ts.types
        self.ts = ts
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Duration = t["builtin_interfaces/msg/Duration"]
        self.Header = t["std_msgs/msg/Header"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.PoseStamped = t[T_POSE]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Vector3Stamped = t[T_VEC3]
        self.Twist = t["geometry_msgs/msg/Twist"]
        self.TwistStamped = t[T_TWIST]
        self.Path = t[T_PATH]
        self.Dim = t["std_msgs/msg/MultiArrayDimension"]
        self.Layout = t["std_msgs/msg/MultiArrayLayout"]
        self.F64A = t[T_F64A]
        self.String = t[T_STRING]
        self.ColorRGBA = t["std_msgs/msg/ColorRGBA"]
        self.Marker = t["visualization_msgs/msg/Marker"]
        self.MarkerArray = t[T_MARKERS]
        self.CompressedImage = t["sensor_msgs/msg/CompressedImage"]
        self.MeshFile = t["visualization_msgs/msg/MeshFile"]

    def header(self, t_ns: int):
        return self.Header(
            stamp=self.Time(sec=t_ns // _NS, nanosec=t_ns % _NS), frame_id=FRAME_ID
        )

    def pose_stamped(self, t_ns: int, px: float, py: float, yaw: float | None):
        if yaw is None:
            q = self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        else:
            q = self.Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))
        return self.PoseStamped(
            header=self.header(t_ns),
            pose=self.Pose(position=self.Point(x=float(px), y=float(py), z=0.0), orientation=q),
        )

    def marker(self, ns: str, mid: int, mtype: int, *, pose=None, scale=(1.0, 1.0, 1.0),
               rgba=(1.0, 1.0, 1.0, 1.0), points=(), text: str = ""):
        if pose is None:
            pose = self.Pose(
                position=self.Point(x=0.0, y=0.0, z=0.0),
                orientation=self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            )
        return self.Marker(
            header=self.header(0),
            ns=ns,
            id=int(mid),
            type=int(mtype),
            action=0,
            pose=pose,
            scale=self.Vector3(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
            color=self.ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
            lifetime=self.Duration(sec=0, nanosec=0),
            frame_locked=False,
            points=list(points),
            colors=[],
            texture_resource="",
            texture=self.CompressedImage(
                header=self.header(0), format="", data=np.zeros(0, dtype=np.uint8)
            ),
            uv_coordinates=[],
            text=text,
            mesh_resource="",
            mesh_file=self.MeshFile(filename="", data=np.zeros(0, dtype=np.uint8)),
            mesh_use_embedded_materials=False,
        )

    def point_pose(self, px: float, py: float, pz: float = 0.0):
        return self.Pose(
            position=self.Point(x=float(px), y=float(py), z=float(pz)),
            orientation=self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        )


# --------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------
def _vec(a: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


class EpisodeWriter:
    """Context manager writing one episode to an MCAP file step by step.

    Usage::

        with EpisodeWriter(path, scene, metadata, dt=0.01) as w:
            for k in range(T + 1):
                w.write_step(k, x[k], u[k] if k < T else None, rho[k], gamma[k], rho_max)
            w.write_samples(samples_x)

    The file is always finished (chunk, summary, index) on exit, also on
    ``KeyboardInterrupt``/``SystemExit``; an interrupted file is a complete
    MCAP holding every step written so far.

    Parameters
    ----------
    path : path-like
        Output ``.mcap`` file; parent directories are created, an existing
        file is overwritten.
    scene : Scene
        Robots, discs, links and STL labels.
    metadata : dict, optional
        JSON-serialisable episode metadata (numpy scalars/arrays accepted).
    dt : float, optional
        Seconds per step; defaults to ``metadata['dt']``.
    path_stride : int, optional
        Publish ``/<robot>/path`` every ``path_stride`` steps (default 10) and
        at the last written step.
    path_max_poses : int, optional
        Decimate published paths to at most ``path_max_poses + 1`` poses
        (default 250).
    chunk_size : int, optional
        MCAP chunk size in bytes (default 1 MiB).
    defer_signals : bool, optional
        Defer SIGINT/SIGTERM while a step is being written (default True).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        scene: Scene,
        metadata: Mapping[str, Any] | None = None,
        *,
        dt: float | None = None,
        path_stride: int = 10,
        path_max_poses: int = 250,
        chunk_size: int = 1 << 20,
        defer_signals: bool = True,
    ) -> None:
        if not isinstance(scene, Scene):
            raise ValueError(f"scene must be a Scene, got {type(scene).__name__}")
        metadata = dict(metadata or {})
        if dt is None:
            if "dt" not in metadata:
                raise ValueError("dt must be given (or present as metadata['dt'])")
            dt = metadata["dt"]
        dt = float(dt)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
        path_stride = _as_int(path_stride, "path_stride")
        path_max_poses = _as_int(path_max_poses, "path_max_poses")
        if path_stride < 1:
            raise ValueError(f"path_stride must be >= 1, got {path_stride}")
        if path_max_poses < 2:
            raise ValueError(f"path_max_poses must be >= 2, got {path_max_poses}")
        self.path = FsPath(path)
        self.scene = scene
        self.metadata = metadata
        self.dt = dt
        self.path_stride = path_stride
        self.path_max_poses = path_max_poses
        self.chunk_size = int(chunk_size)
        self.defer_signals = bool(defer_signals)
        self._info_json = _dumps(
            {"format": FORMAT, "dt": dt, "metadata": metadata, "scene": scene.to_dict()}
        )
        self._metadata_json = _dumps(metadata)
        self._writer = None
        self._file = None
        self._closed = False
        self._next_k = 0
        self._scene_written = False
        self._samples_written = False
        self._seq: dict[int, int] = {}
        self._poses: list[list[Any]] = [[] for _ in scene.robot_names]
        self._yaw: list[float | None] = [None] * scene.n_robots
        self._last_path_k = -1
        self._x0: np.ndarray | None = None

    # -- context management ------------------------------------------------
    def __enter__(self) -> "EpisodeWriter":
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close()
        return False

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._closed

    @property
    def n_written(self) -> int:
        """Number of steps written so far."""
        return self._next_k

    def _guard(self):
        return _deferred_signals() if self.defer_signals else contextlib.nullcontext()

    def open(self) -> None:
        """Open the file and write header, channels, metadata and ``/episode/info``."""
        if self._writer is not None or self._closed:
            raise ValueError("EpisodeWriter can be opened only once")
        from mcap.writer import CompressionType, Writer

        self._m = _Msgs()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._guard():
            self._file = open(self.path, "wb")
            try:
                w = Writer(self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
                w.start(profile="ros2", library=_library_string())
                self._writer = w
                self._register_channels()
                w.add_metadata(
                    "episode",
                    {
                        "format": FORMAT,
                        "dt": repr(self.dt),
                        "metadata": self._metadata_json,
                        "scene": _dumps(self.scene.to_dict()),
                    },
                )
                self._add(self._ch_info, 0, self._m.String(data=self._info_json), T_STRING)
            except BaseException:
                self._abort()
                raise

    def _abort(self) -> None:
        try:
            if self._writer is not None:
                self._writer.finish()
        except Exception:  # pragma: no cover - best effort
            pass
        finally:
            self._writer = None
            if self._file is not None:
                self._file.close()
            self._closed = True

    def _register_channels(self) -> None:
        ts = self._m.ts
        w = self._writer
        schema_ids: dict[str, int] = {}

        def channel(topic: str, typename: str, qos: str) -> int:
            if typename not in schema_ids:
                text, _ = ts.generate_msgdef(typename, ros_version=2)
                schema_ids[typename] = w.register_schema(
                    name=typename, encoding="ros2msg", data=text.encode()
                )
            cid = w.register_channel(
                topic=topic,
                message_encoding="cdr",
                schema_id=schema_ids[typename],
                metadata={"offered_qos_profiles": qos, "topic_type_hash": ts.hash_rihs01(typename)},
            )
            self._seq[cid] = 0
            return cid

        self._ch_info = channel("/episode/info", T_STRING, QOS_LATCHED)
        self._ch_scene = channel("/scene", T_MARKERS, QOS_LATCHED)
        names = self.scene.robot_names
        self._ch_pose = [channel(f"/{r}/pose", T_POSE, QOS_STREAM) for r in names]
        self._ch_path = [channel(f"/{r}/path", T_PATH, QOS_STREAM) for r in names]
        self._ch_cmd = [channel(f"/{r}/cmd_vel", T_TWIST, QOS_STREAM) for r in names]
        self._ch_rob = channel("/stl/robustness", T_F64A, QOS_STREAM)
        self._ch_funnel = [
            channel(f"/stl/phi{i + 1}/funnel", T_VEC3, QOS_STREAM)
            for i in range(self.scene.n_subtasks)
        ]
        self._ch_samples = [channel(f"/samples/{r}", T_PATH, QOS_STREAM) for r in names]
        self._channel = channel

    def _add(self, cid: int, t_ns: int, msg: Any, typename: str) -> None:
        data = self._m.ts.serialize_cdr(msg, typename)
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid, log_time=t_ns, data=bytes(data), publish_time=t_ns, sequence=seq
        )

    def _check_open(self) -> None:
        if self._writer is None:
            raise ValueError("EpisodeWriter is not open (use it as a context manager)")

    # -- scene -------------------------------------------------------------
    def _write_scene(self) -> None:
        m = self._m
        markers = []
        for i, d in enumerate(self.scene.discs):
            markers.append(
                m.marker(
                    "discs", i, 3, pose=m.point_pose(d.center[0], d.center[1], 0.0),
                    scale=(2.0 * d.radius, 2.0 * d.radius, _DISC_HEIGHT), rgba=_DISC_RGBA[d.kind],
                )
            )
            markers.append(
                m.marker(
                    "disc_labels", i, 9,
                    pose=m.point_pose(d.center[0], d.center[1] + d.radius + 0.15, 0.1),
                    scale=(0.0, 0.0, 0.25), rgba=(0.1, 0.1, 0.1, 1.0), text=d.label or d.kind,
                )
            )
        if self._x0 is not None:
            x0 = self._x0
            for i, name in enumerate(self.scene.robot_names):
                markers.append(
                    m.marker(
                        "robot_labels", i, 9, pose=m.point_pose(x0[2 * i], x0[2 * i + 1] - 0.25, 0.1),
                        scale=(0.0, 0.0, 0.25), rgba=(0.0, 0.0, 0.0, 1.0), text=name,
                    )
                )
            if self.scene.links:
                pts = []
                for a, b in self.scene.links:
                    pts.append(m.Point(x=float(x0[2 * a]), y=float(x0[2 * a + 1]), z=0.0))
                    pts.append(m.Point(x=float(x0[2 * b]), y=float(x0[2 * b + 1]), z=0.0))
                markers.append(
                    m.marker("links", 0, 5, scale=(0.03, 0.0, 0.0), rgba=(0.4, 0.4, 0.4, 0.9), points=pts)
                )
        self._add(self._ch_scene, 0, m.MarkerArray(markers=markers), T_MARKERS)
        self._scene_written = True

    # -- steps -------------------------------------------------------------
    def write_step(
        self,
        k: int,
        x_k: Any,
        u_k: Any | None,
        rho_k: Any,
        gamma_k: Any,
        rho_max: Any,
    ) -> None:
        """Write sample ``k`` (``k = 0, 1, 2, ...`` consecutively).

        Parameters
        ----------
        k : int
            Sample index; must equal the number of steps written so far.
        x_k : array_like, shape (n,)
            State at ``t_k``.
        u_k : array_like, shape (n,), or None
            Command applied at step ``k``; ``None`` at the last sample ``T``.
        rho_k, gamma_k, rho_max : array_like, shape (M,)
            ``rho_psi(t_k)``, ``gamma(t_k)`` and ``rho_max``.
        """
        self._check_open()
        k = _as_int(k, "k")
        if k != self._next_k:
            raise ValueError(
                f"steps must be written consecutively from 0: expected k={self._next_k}, got {k}"
            )
        n, mm = 2 * self.scene.n_robots, self.scene.n_subtasks
        x_k = _vec(x_k, (n,), "x_k")
        u_k = None if u_k is None else _vec(u_k, (n,), "u_k")
        rho_k = _vec(rho_k, (mm,), "rho_k")
        gamma_k = _vec(gamma_k, (mm,), "gamma_k")
        rho_max = _vec(rho_max, (mm,), "rho_max")
        m = self._m
        t = stamp_ns(k, self.dt)
        with self._guard():
            if not self._scene_written:
                self._x0 = x_k.copy()
                self._write_scene()
            for i in range(self.scene.n_robots):
                if u_k is not None:
                    ux, uy = float(u_k[2 * i]), float(u_k[2 * i + 1])
                    if math.hypot(ux, uy) >= 1e-12:
                        self._yaw[i] = math.atan2(uy, ux)
                pose = m.pose_stamped(t, x_k[2 * i], x_k[2 * i + 1], self._yaw[i])
                self._poses[i].append(pose)
                self._add(self._ch_pose[i], t, pose, T_POSE)
            if u_k is not None:
                for i in range(self.scene.n_robots):
                    msg = m.TwistStamped(
                        header=m.header(t),
                        twist=m.Twist(
                            linear=m.Vector3(x=float(u_k[2 * i]), y=float(u_k[2 * i + 1]), z=0.0),
                            angular=m.Vector3(x=0.0, y=0.0, z=0.0),
                        ),
                    )
                    self._add(self._ch_cmd[i], t, msg, T_TWIST)
            layout = m.Layout(dim=[m.Dim(label="subtask", size=mm, stride=mm)], data_offset=0)
            self._add(self._ch_rob, t, m.F64A(layout=layout, data=rho_k.copy()), T_F64A)
            for i in range(mm):
                msg = m.Vector3Stamped(
                    header=m.header(t),
                    vector=m.Vector3(x=float(rho_k[i]), y=float(gamma_k[i]), z=float(rho_max[i])),
                )
                self._add(self._ch_funnel[i], t, msg, T_VEC3)
            self._next_k = k + 1
            if k % self.path_stride == 0:
                self._write_paths()

    def _write_paths(self) -> None:
        k = self._next_k - 1
        t = stamp_ns(k, self.dt)
        for i in range(self.scene.n_robots):
            poses = self._poses[i]
            sel = [poses[j] for j in _decimate(len(poses), self.path_max_poses)]
            self._add(self._ch_path[i], t, self._m.Path(header=self._m.header(t), poses=sel), T_PATH)
        self._last_path_k = k

    def write_samples(self, samples_x: Any, *, stride: int = 1) -> None:
        """Write the sample cloud: one ``/samples/<robot>`` Path per rollout.

        Parameters
        ----------
        samples_x : array_like, shape (N, T+1, n)
            Sampled rollouts.
        stride : int, optional
            Keep the time indices :func:`sample_indices` ``(T, stride)``.
        """
        self._check_open()
        if self._samples_written:
            raise ValueError("write_samples may be called only once per episode")
        s = np.asarray(samples_x, dtype=np.float64)
        n = 2 * self.scene.n_robots
        if s.ndim != 3 or s.shape[2] != n or s.shape[1] < 1:
            raise ValueError(f"samples_x must have shape (N, T+1, {n}), got {s.shape}")
        idx = sample_indices(s.shape[1] - 1, stride)
        stamps = [stamp_ns(int(k), self.dt) for k in idx]
        m = self._m
        with self._guard():
            for j in range(s.shape[0]):
                for i in range(self.scene.n_robots):
                    poses = [
                        m.pose_stamped(tk, s[j, k, 2 * i], s[j, k, 2 * i + 1], None)
                        for tk, k in zip(stamps, idx)
                    ]
                    self._add(self._ch_samples[i], 0, m.Path(header=m.header(0), poses=poses), T_PATH)
            # the whole cloud in one latched message: a 3D panel shows only the latest message
            # of a topic, so the per-rollout Paths above would show one rollout at a time
            strips = []
            for i in range(self.scene.n_robots):
                for j in range(s.shape[0]):
                    pts = [m.Point(x=float(s[j, k, 2 * i]), y=float(s[j, k, 2 * i + 1]), z=0.0)
                           for k in idx]
                    strips.append(m.marker(f"samples/{self.scene.robot_names[i]}", j, 4,
                                           scale=(0.01, 0.0, 0.0), rgba=(0.5, 0.5, 0.5, 0.35),
                                           points=pts))
            ch = self._channel("/scene/samples", T_MARKERS, QOS_LATCHED)
            self._add(ch, 0, m.MarkerArray(markers=strips), T_MARKERS)
            self._samples_written = True

    def close(self) -> None:
        """Publish the final paths (and the scene if still missing) and finish the file.

        Idempotent; signals are deferred until the file is complete.
        """
        if self._closed:
            return
        with _deferred_signals():
            try:
                if self._writer is not None:
                    try:
                        if not self._scene_written:
                            self._write_scene()
                        if self._next_k > 0 and self._last_path_k != self._next_k - 1:
                            self._write_paths()
                    finally:
                        self._writer.finish()
            finally:
                self._writer = None
                if self._file is not None:
                    self._file.close()
                self._closed = True


def _validate_episode(scene: Scene, ep: Episode) -> None:
    if not isinstance(ep, Episode):
        raise ValueError(f"episode must be an Episode, got {type(ep).__name__}")
    n, mm = 2 * scene.n_robots, scene.n_subtasks
    x = np.asarray(ep.x)
    if x.ndim != 2 or x.shape[1] != n or x.shape[0] < 1:
        raise ValueError(f"episode.x must have shape (T+1, {n}), got {x.shape}")
    T = x.shape[0] - 1
    for name, shape in (("u", (T, n)), ("rho_psi", (T + 1, mm)), ("gamma", (T + 1, mm)), ("rho_max", (mm,))):
        arr = np.asarray(getattr(ep, name))
        if arr.shape != shape:
            raise ValueError(f"episode.{name} must have shape {shape}, got {arr.shape}")
    if ep.samples_x is not None:
        s = np.asarray(ep.samples_x)
        if s.ndim != 3 or s.shape[1:] != (T + 1, n):
            raise ValueError(f"episode.samples_x must have shape (N, {T + 1}, {n}), got {s.shape}")
    if not isinstance(ep.metadata, Mapping):
        raise ValueError(f"episode.metadata must be a dict, got {type(ep.metadata).__name__}")


def write_episode(
    path: str | os.PathLike,
    scene: Scene,
    episode: Episode,
    *,
    sample_stride: int = 1,
    path_stride: int = 10,
    path_max_poses: int = 250,
) -> FsPath:
    """Write a whole episode to ``path`` (see the module docstring for topics).

    Parameters
    ----------
    path : path-like
        Output ``.mcap`` file.
    scene : Scene
    episode : Episode
    sample_stride : int, optional
        Time subsampling of the sample cloud (default 1, every sample).
    path_stride, path_max_poses : int, optional
        See :class:`EpisodeWriter`.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    _validate_episode(scene, episode)
    sample_stride = _as_int(sample_stride, "sample_stride")
    if sample_stride < 1:
        raise ValueError(f"sample_stride must be >= 1, got {sample_stride}")
    x = np.asarray(episode.x, dtype=np.float64)
    u = np.asarray(episode.u, dtype=np.float64)
    rho = np.asarray(episode.rho_psi, dtype=np.float64)
    gamma = np.asarray(episode.gamma, dtype=np.float64)
    rho_max = np.asarray(episode.rho_max, dtype=np.float64)
    T = x.shape[0] - 1
    with EpisodeWriter(
        path, scene, episode.metadata, dt=episode.dt, path_stride=path_stride, path_max_poses=path_max_poses
    ) as w:
        if episode.samples_x is not None:
            w.write_samples(episode.samples_x, stride=sample_stride)
        for k in range(T + 1):
            w.write_step(k, x[k], u[k] if k < T else None, rho[k], gamma[k], rho_max)
    return w.path


# --------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------
def _open_reader(f):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    return make_reader(f, decoder_factories=[DecoderFactory()])


def _read_info(reader) -> dict | None:
    for rec in reader.iter_metadata():
        if rec.name == "episode" and "scene" in rec.metadata:
            d = rec.metadata
            return {
                "format": d.get("format", ""),
                "dt": float(d["dt"]),
                "metadata": json.loads(d.get("metadata", "{}")),
                "scene": json.loads(d["scene"]),
            }
    return None


def read_episode(path: str | os.PathLike, *, samples: bool = True) -> tuple[Scene, Episode]:
    """Read an episode written by :class:`EpisodeWriter`.

    Uses the ``mcap`` reader with the ``mcap_ros2`` decoder.  For a file
    interrupted mid-episode the arrays hold the samples written so far
    (``x`` has as many rows as the highest recorded pose index + 1; entries
    missing on some topic are NaN).

    Parameters
    ----------
    path : path-like
    samples : bool, optional
        Decode the sample cloud (default True; it dominates the read time).

    Returns
    -------
    scene : Scene
    episode : Episode
        ``samples_x`` (or None) is on the time grid of the recorded sample
        paths (:func:`sample_indices`); None if ``samples`` is False.

    Raises
    ------
    ValueError
        If the file lacks the episode information.
    """
    with open(path, "rb") as f:
        reader = _open_reader(f)
        info = _read_info(reader)
        summary = reader.get_summary()
        # the paths and the scene are derived data: not decoded (they dominate decoding time)
        skip = {"/scene"} | ({c.topic for c in summary.channels.values()
                              if c.topic.endswith("/path") or (not samples and c.topic.startswith("/samples/"))}
                             if summary is not None else set())
        topics = None if summary is None else sorted(
            {c.topic for c in summary.channels.values()} - skip)
        msgs = []
        for schema, channel, message, decoded in reader.iter_decoded_messages(
                topics=topics, log_time_order=False):
            if info is None and channel.topic == "/episode/info":
                info = json.loads(decoded.data)
            msgs.append((channel.topic, message.log_time, message.sequence, decoded))
    if info is None:
        raise ValueError(f"{path}: no episode information (not written by stl_pi2_ros.recording?)")
    scene = Scene.from_dict(info["scene"])
    dt = float(info["dt"])
    R, mm = scene.n_robots, scene.n_subtasks
    idx_robot = {}
    for i, r in enumerate(scene.robot_names):
        idx_robot[f"/{r}/pose"] = ("pose", i)
        idx_robot[f"/{r}/cmd_vel"] = ("cmd", i)
        idx_robot[f"/samples/{r}"] = ("samples", i)
    for i in range(mm):
        idx_robot[f"/stl/phi{i + 1}/funnel"] = ("funnel", i)
    idx_robot["/stl/robustness"] = ("rob", 0)

    def k_of(t_ns: int) -> int:
        k = int(round(t_ns / (dt * 1e9)))
        if stamp_ns(k, dt) != t_ns:
            raise ValueError(f"{path}: stamp {t_ns} ns is not on the dt={dt} grid")
        return k

    pose, cmd, rob, fun = {}, {}, {}, {}
    cloud: dict[int, list[tuple[int, Any]]] = {i: [] for i in range(R)}
    for topic, t_ns, seq, d in msgs:
        kind, i = idx_robot.get(topic, (None, None))
        if kind == "pose":
            pose[(k_of(t_ns), i)] = (d.pose.position.x, d.pose.position.y)
        elif kind == "cmd":
            cmd[(k_of(t_ns), i)] = (d.twist.linear.x, d.twist.linear.y)
        elif kind == "rob":
            rob[k_of(t_ns)] = np.asarray(d.data, dtype=np.float64)
        elif kind == "funnel":
            fun[(k_of(t_ns), i)] = (d.vector.x, d.vector.y, d.vector.z)
        elif kind == "samples" and samples:
            cloud[i].append((seq, d))

    K = 1 + max([k for k, _ in pose] + [k for k in rob] + [k for k, _ in fun], default=-1)
    Ku = 1 + max([k for k, _ in cmd], default=-1)
    x = np.full((K, 2 * R), np.nan)
    for (k, i), (px, py) in pose.items():
        x[k, 2 * i], x[k, 2 * i + 1] = px, py
    u = np.full((Ku, 2 * R), np.nan)
    for (k, i), (ux, uy) in cmd.items():
        u[k, 2 * i], u[k, 2 * i + 1] = ux, uy
    rho = np.full((K, mm), np.nan)
    for k, v in rob.items():
        if v.shape == (mm,):
            rho[k] = v
    gamma = np.full((K, mm), np.nan)
    rho_max = np.full((mm,), np.nan)
    for (k, i), (_, gy, gz) in sorted(fun.items()):
        gamma[k, i] = gy
        if np.isnan(rho_max[i]):
            rho_max[i] = gz

    samples_x = None
    counts = {len(v) for v in cloud.values()}
    if max(counts, default=0) > 0:
        N = min(counts)
        lengths = {len(d.poses) for v in cloud.values() for _, d in v}
        Ts = min(lengths)
        samples_x = np.full((N, Ts, 2 * R), np.nan)
        for i, v in cloud.items():
            v = sorted(v, key=lambda e: e[0])
            for j, (_, d) in enumerate(v[:N]):
                for k, p in enumerate(d.poses[:Ts]):
                    samples_x[j, k, 2 * i] = p.pose.position.x
                    samples_x[j, k, 2 * i + 1] = p.pose.position.y
    ep = Episode(dt=dt, x=x, u=u, rho_psi=rho, gamma=gamma, rho_max=rho_max,
                 samples_x=samples_x, metadata=info["metadata"])
    return scene, ep


def _qos_summary(yaml_text: str) -> str:
    fields = {}
    for line in yaml_text.splitlines():
        line = line.strip().lstrip("- ")
        if ":" in line:
            key, _, val = line.partition(":")
            if val.strip():
                fields.setdefault(key.strip(), val.strip())
    if not fields:
        return ""
    rel = fields.get("reliability", "?")
    dur = fields.get("durability", "?")
    hist = fields.get("history", "?")
    depth = fields.get("depth", "?")
    return f"{rel}/{dur}/{hist}({depth})"


def _scan(f) -> tuple:
    """Linear scan of an MCAP without a usable summary, stopping at a damaged tail.

    Returns channels, schemas, message counts, metadata records and the
    number of chunks.
    """
    from mcap.records import Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    channels, schemas, counts, records = {}, {}, {}, []
    times = []
    n_chunks = 0
    f.seek(0)
    try:
        for record in StreamReader(f, skip_magic=False, record_size_limit=1 << 30).records:
            inner = [record]
            if isinstance(record, Chunk):
                n_chunks += 1
                inner = list(breakup_chunk(record))
            for r in inner:
                if isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Message):
                    counts[r.channel_id] = counts.get(r.channel_id, 0) + 1
                    times.append(r.log_time)
                elif isinstance(r, Metadata):
                    records.append(r)
    except Exception:  # truncated or damaged tail: keep what was read
        pass
    t = (min(times), max(times)) if times else (0, 0)
    return channels, schemas, counts, records, n_chunks, t


def inspect(path: str | os.PathLike) -> dict:
    """Summarise an MCAP file (any ROS 2 MCAP; episode metadata if present).

    A finished file is summarised from its summary section; a file without
    one (e.g. a writer killed with SIGKILL) is scanned linearly up to its
    damaged tail and reported with ``complete = False``.

    Returns
    -------
    dict
        Keys ``path``, ``file_size_bytes``, ``complete``, ``profile``,
        ``library``, ``message_count``, ``start_s``, ``end_s``,
        ``duration_s``, ``chunk_count``, ``topics`` (list of dicts with
        ``topic``, ``type``, ``count``, ``encoding``, ``schema_encoding``,
        ``qos``, ``type_hash``), ``metadata_records`` (names), ``episode``
        (the episode metadata dict or None) and ``dt`` (s, or None).
    """
    from mcap.reader import make_reader

    path = FsPath(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        try:
            summary = reader.get_summary()
        except Exception:  # no footer: unfinished file
            summary = None
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            counts = dict(st.channel_message_counts)
            t0, t1 = st.message_start_time, st.message_end_time
            chunks = st.chunk_count
            channels, schemas = summary.channels, summary.schemas
            meta = list(reader.iter_metadata())
            complete = True
        else:
            channels, schemas, counts, meta, chunks, (t0, t1) = _scan(f)
            complete = False
    topics = []
    for cid, ch in sorted(channels.items()):
        sc = schemas.get(ch.schema_id)
        topics.append({
            "topic": ch.topic,
            "type": sc.name if sc is not None else "",
            "count": int(counts.get(cid, 0)),
            "encoding": ch.message_encoding,
            "schema_encoding": sc.encoding if sc is not None else "",
            "qos": _qos_summary(ch.metadata.get("offered_qos_profiles", "")),
            "type_hash": ch.metadata.get("topic_type_hash", ""),
        })
    episode, dt = None, None
    for rec in meta:
        if rec.name == "episode":
            try:
                episode = json.loads(rec.metadata.get("metadata", "null"))
                dt = float(rec.metadata["dt"]) if "dt" in rec.metadata else None
            except (ValueError, KeyError):
                episode = None
    return {
        "path": str(path),
        "file_size_bytes": path.stat().st_size,
        "complete": complete,
        "profile": header.profile,
        "library": header.library,
        "message_count": int(sum(counts.values())),
        "start_s": t0 / 1e9,
        "end_s": t1 / 1e9,
        "duration_s": (t1 - t0) / 1e9,
        "chunk_count": chunks,
        "topics": sorted(topics, key=lambda d: d["topic"]),
        "metadata_records": [r.name for r in meta],
        "episode": episode,
        "dt": dt,
    }


def format_inspection(info: Mapping[str, Any]) -> str:
    """Readable multi-line table of :func:`inspect` output."""
    lines = [
        f"file:      {info['path']}  ({info['file_size_bytes'] / 1024:.1f} KiB)",
        f"profile:   {info['profile']}   library: {info['library']}",
        f"messages:  {info['message_count']}   chunks: {info.get('chunk_count')}"
        + ("" if info.get("complete", True)
           else "   INCOMPLETE (no summary; scanned up to the damaged tail)"),
        f"time:      {info['start_s']:.3f} s .. {info['end_s']:.3f} s  (duration {info['duration_s']:.3f} s)",
    ]
    if info.get("dt") is not None:
        lines.append(f"dt:        {info['dt']} s")
    rows = [("topic", "type", "count", "qos")] + [
        (t["topic"], t["type"], str(t["count"]), t["qos"]) for t in info["topics"]
    ]
    widths = [max(len(r[c]) for r in rows) for c in range(4)]
    lines.append("")
    for n, r in enumerate(rows):
        lines.append(
            "  ".join([r[0].ljust(widths[0]), r[1].ljust(widths[1]), r[2].rjust(widths[2]), r[3]]).rstrip()
        )
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    ep = info.get("episode")
    if ep:
        lines.append("")
        lines.append("episode metadata:")
        keyw = max(len(str(k)) for k in ep)
        for k, v in ep.items():
            text = json.dumps(v) if not isinstance(v, str) else v
            if len(text) > 100:
                text = text[:97] + "..."
            lines.append(f"  {str(k).ljust(keyw)}  {text}")
    return "\n".join(lines)


def inspect_main(path: str | os.PathLike) -> str:
    """Text printed by ``stl-pi2 inspect FILE.mcap``.

    Raises
    ------
    ValueError
        If ``path`` does not exist or is not an MCAP file.
    """
    p = FsPath(path)
    if not p.is_file():
        raise ValueError(f"no such file: {p}")
    try:
        return format_inspection(inspect(p))
    except ValueError:
        raise
    except Exception as exc:  # mcap raises its own error types
        raise ValueError(f"{p}: not a readable MCAP file ({exc})") from exc

"""Writing an episode to one MCAP file.

Step by step (``EpisodeWriter``) or whole (``write_episode``); see the package docstring for
the topics.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path as FsPath
from typing import Any, Mapping

import numpy as np

from ..errors import ConfigError, RecordingError, ShapeError
from ..signals import deferred_signals
from . import cdr
from .display import DisplayTrack, due
from .episode import FORMAT, Episode, Scene, _as_int, sample_indices, stamp_ns
from .messages import (
    DISC_HEIGHT,
    DISC_RGBA,
    FRAME_ID,
    MARKER_CYLINDER,
    MARKER_LINE_LIST,
    MARKER_TEXT_VIEW_FACING,
    QOS_LATCHED,
    QOS_STREAM,
    T_F64A,
    T_MARKERS,
    T_PATH,
    T_POSE,
    T_STRING,
    T_TWIST,
    T_VEC3,
    ROS_DISTRO,
    ROSBAG2_METADATA,
    ROSBAG2_SERIALIZED_METADATA,
    Msgs,
)


def _library_string() -> str:
    from importlib import metadata as md

    try:
        ver = md.version("stl_pi2_ros")
    except md.PackageNotFoundError:
        from .._version import __version__ as ver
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
        raise ConfigError(f"episode metadata must be JSON-serialisable: {exc}") from None


def _vec(a: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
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
            raise ConfigError(f"scene must be a Scene, got {type(scene).__name__}")
        metadata = dict(metadata or {})
        if dt is None:
            if "dt" not in metadata:
                raise ConfigError("dt must be given (or present as metadata['dt'])")
            dt = metadata["dt"]
        dt = float(dt)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ConfigError(f"dt must be positive and finite, got {dt!r}")
        path_stride = _as_int(path_stride, "path_stride")
        path_max_poses = _as_int(path_max_poses, "path_max_poses")
        if path_stride < 1:
            raise ConfigError(f"path_stride must be >= 1, got {path_stride}")
        if path_max_poses < 2:
            raise ConfigError(f"path_max_poses must be >= 2, got {path_max_poses}")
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
        self._track = DisplayTrack(scene.n_robots, path_max_poses)
        # _track.poses as arrays, for the paths: stamp of step k, and (x, y, qz, qw) of robot i
        self._pose_t = np.zeros(0, dtype=np.int64)
        self._pose_v = np.zeros((0, scene.n_robots, 4))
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
        return deferred_signals() if self.defer_signals else contextlib.nullcontext()

    def open(self) -> None:
        """Open the file and write header, channels, metadata and ``/episode/info``."""
        if self._writer is not None or self._closed:
            raise RecordingError("EpisodeWriter can be opened only once")
        from mcap.writer import CompressionType, Writer

        self._m = Msgs()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._guard():
            self._file = open(self.path, "wb")
            try:
                w = Writer(self._file, chunk_size=self.chunk_size,
                           compression=CompressionType.ZSTD)
                w.start(profile="ros2", library=_library_string())
                self._writer = w
                self._register_channels()
                # what rosbag2 Jazzy's MCAP storage writes (serialized_metadata), plus the
                # ROS_DISTRO key its reader also accepts: `ros2 bag info` shows the distro
                w.add_metadata(ROSBAG2_METADATA,
                               {"serialized_metadata": ROSBAG2_SERIALIZED_METADATA,
                                "ROS_DISTRO": ROS_DISTRO})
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
                metadata={"offered_qos_profiles": qos,
                          "topic_type_hash": ts.hash_rihs01(typename)},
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
            channel(f"/stl/{name}/funnel", T_VEC3, QOS_STREAM)
            for name in self.scene.subtask_names
        ]
        self._ch_samples = [channel(f"/samples/{r}", T_PATH, QOS_STREAM) for r in names]
        self._channel = channel

    def _add(self, cid: int, t_ns: int, msg: Any, typename: str) -> None:
        """Write a rosbags message object (the messages written once: info, scene)."""
        self._add_cdr(cid, t_ns, bytes(self._m.ts.serialize_cdr(msg, typename)))

    def _add_cdr(self, cid: int, t_ns: int, data: bytes) -> None:
        """Write a serialised message (``cdr``) on channel ``cid`` at ``t_ns``."""
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq
        )

    def _check_open(self) -> None:
        if self._writer is None:
            raise RecordingError("EpisodeWriter is not open (use it as a context manager)")

    # -- scene -------------------------------------------------------------
    def _write_scene(self) -> None:
        m = self._m
        markers = []
        for i, d in enumerate(self.scene.discs):
            markers.append(
                m.marker(
                    "discs", i, MARKER_CYLINDER, pose=m.point_pose(d.center[0], d.center[1], 0.0),
                    scale=(2.0 * d.radius, 2.0 * d.radius, DISC_HEIGHT), rgba=DISC_RGBA[d.kind],
                )
            )
            markers.append(
                m.marker(
                    "disc_labels", i, MARKER_TEXT_VIEW_FACING,
                    pose=m.point_pose(d.center[0], d.center[1] + d.radius + 0.15, 0.1),
                    scale=(0.0, 0.0, 0.25), rgba=(0.1, 0.1, 0.1, 1.0), text=d.label or d.kind,
                )
            )
        if self._x0 is not None:
            x0 = self._x0
            for i, name in enumerate(self.scene.robot_names):
                markers.append(
                    m.marker(
                        "robot_labels", i, MARKER_TEXT_VIEW_FACING,
                        pose=m.point_pose(x0[2 * i], x0[2 * i + 1] - 0.25, 0.1),
                        scale=(0.0, 0.0, 0.25), rgba=(0.0, 0.0, 0.0, 1.0), text=name,
                    )
                )
            if self.scene.links:
                pts = []
                for a, b in self.scene.links:
                    pts.append(m.Point(x=float(x0[2 * a]), y=float(x0[2 * a + 1]), z=0.0))
                    pts.append(m.Point(x=float(x0[2 * b]), y=float(x0[2 * b + 1]), z=0.0))
                markers.append(
                    m.marker("links", 0, MARKER_LINE_LIST, scale=(
                        0.03, 0.0, 0.0), rgba=(0.4, 0.4, 0.4, 0.9), points=pts)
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
            raise RecordingError(
                f"steps must be written consecutively from 0: expected k={self._next_k}, got {k}"
            )
        n, mm = 2 * self.scene.n_robots, self.scene.n_subtasks
        x_k = _vec(x_k, (n,), "x_k")
        u_k = None if u_k is None else _vec(u_k, (n,), "u_k")
        rho_k = _vec(rho_k, (mm,), "rho_k")
        gamma_k = _vec(gamma_k, (mm,), "gamma_k")
        rho_max = _vec(rho_max, (mm,), "rho_max")
        t = stamp_ns(k, self.dt)
        with self._guard():
            if not self._scene_written:
                self._x0 = x_k.copy()
                self._write_scene()
            if k == len(self._pose_t):                          # grow the path arrays
                cap = max(16, 2 * k)
                t_new, v_new = np.zeros(cap, dtype=np.int64), np.zeros(
                    (cap,) + self._pose_v.shape[1:])
                t_new[:k], v_new[:k] = self._pose_t, self._pose_v
                self._pose_t, self._pose_v = t_new, v_new
            self._pose_t[k] = t
            for i, p in enumerate(self._track.add(t, x_k, u_k)):
                _, _, qz, qw = p.quaternion
                self._pose_v[k, i] = (p.x, p.y, qz, qw)
                self._add_cdr(self._ch_pose[i], t, cdr.pose_stamped_cdr(
                    t, FRAME_ID, p.x, p.y, qz, qw))
            if u_k is not None:
                uu = u_k.tolist()
                for i in range(self.scene.n_robots):
                    self._add_cdr(self._ch_cmd[i], t, cdr.twist_stamped_cdr(
                        t, FRAME_ID, (uu[2 * i], uu[2 * i + 1], 0.0), (0.0, 0.0, 0.0)))
            self._add_cdr(self._ch_rob, t, cdr.float64_multiarray_cdr(
                [("subtask", mm, mm)], 0, rho_k))
            for i, (r, g, rm) in enumerate(zip(rho_k.tolist(), gamma_k.tolist(),
                                               rho_max.tolist())):
                self._add_cdr(self._ch_funnel[i], t,
                              cdr.vector3_stamped_cdr(t, FRAME_ID, r, g, rm))
            self._next_k = k + 1
            if due(k, self.path_stride):
                self._write_paths()

    def _write_paths(self) -> None:
        k = self._next_k - 1
        t = stamp_ns(k, self.dt)
        for i in range(self.scene.n_robots):
            sel = np.asarray(self._track.path_indices(i), dtype=np.intp)
            x, y, qz, qw = self._pose_v[sel, i].T
            self._add_cdr(self._ch_path[i], t, cdr.path_cdr(
                t, FRAME_ID, self._pose_t[sel], x, y, qz, qw))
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
            raise RecordingError("write_samples may be called only once per episode")
        s = np.asarray(samples_x, dtype=np.float64)
        n = 2 * self.scene.n_robots
        if s.ndim != 3 or s.shape[2] != n or s.shape[1] < 1:
            raise ShapeError(f"samples_x must have shape (N, T+1, {n}), got {s.shape}")
        idx = sample_indices(s.shape[1] - 1, stride)
        stamps = np.array([stamp_ns(int(k), self.dt) for k in idx], dtype=np.int64)
        N, R, K = s.shape[0], self.scene.n_robots, len(idx)
        px = s[:, idx, 0::2].transpose(0, 2, 1)                # (N, R, K): rollout j, robot i
        py = s[:, idx, 1::2].transpose(0, 2, 1)
        with self._guard():
            # rollout j's path of robot i is row j R + i, identity orientation
            rows = cdr.paths_cdr(0, FRAME_ID, stamps, px.reshape(N * R, K), py.reshape(N * R, K))
            for j in range(N):
                for i in range(R):
                    self._add_cdr(self._ch_samples[i], 0, rows[j * R + i].tobytes())
            # the whole cloud in one latched message: a 3D panel shows only the latest message
            # of a topic, so the per-rollout Paths above would show one rollout at a time;
            # marker (robot i, rollout j) in robot-major order, namespace samples/<robot>, id j
            names = self.scene.robot_names
            strips = cdr.line_strips_cdr(
                FRAME_ID, [f"samples/{names[i]}" for i in range(R) for _ in range(N)],
                [j for _ in range(R) for j in range(N)],
                px.transpose(1, 0, 2).reshape(R * N, K), py.transpose(1, 0, 2).reshape(R * N, K),
                0.01, (0.5, 0.5, 0.5, 0.35))
            ch = self._channel("/scene/samples", T_MARKERS, QOS_LATCHED)
            self._add_cdr(ch, 0, strips)
            self._samples_written = True

    def close(self) -> None:
        """Publish the final paths (and the scene if still missing) and finish the file.

        Idempotent; signals are deferred until the file is complete.
        """
        if self._closed:
            return
        with deferred_signals():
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
        raise ConfigError(f"episode must be an Episode, got {type(ep).__name__}")
    n, mm = 2 * scene.n_robots, scene.n_subtasks
    x = np.asarray(ep.x)
    if x.ndim != 2 or x.shape[1] != n or x.shape[0] < 1:
        raise ShapeError(f"episode.x must have shape (T+1, {n}), got {x.shape}")
    T = x.shape[0] - 1
    for name, shape in (("u", (T, n)), ("rho_psi", (T + 1, mm)), ("gamma", (T + 1, mm)),
                        ("rho_max", (mm,))):
        arr = np.asarray(getattr(ep, name))
        if arr.shape != shape:
            raise ShapeError(f"episode.{name} must have shape {shape}, got {arr.shape}")
    if ep.samples_x is not None:
        s = np.asarray(ep.samples_x)
        if s.ndim != 3 or s.shape[1:] != (T + 1, n):
            raise ShapeError(f"episode.samples_x must have shape (N, {T + 1}, {n}), got {s.shape}")
    if not isinstance(ep.metadata, Mapping):
        raise ConfigError(f"episode.metadata must be a dict, got {type(ep.metadata).__name__}")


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
        raise ConfigError(f"sample_stride must be >= 1, got {sample_stride}")
    x = np.asarray(episode.x, dtype=np.float64)
    u = np.asarray(episode.u, dtype=np.float64)
    rho = np.asarray(episode.rho_psi, dtype=np.float64)
    gamma = np.asarray(episode.gamma, dtype=np.float64)
    rho_max = np.asarray(episode.rho_max, dtype=np.float64)
    T = x.shape[0] - 1
    with EpisodeWriter(
        path, scene, episode.metadata, dt=episode.dt, path_stride=path_stride,
        path_max_poses=path_max_poses,
    ) as w:
        if episode.samples_x is not None:
            w.write_samples(episode.samples_x, stride=sample_stride)
        for k in range(T + 1):
            w.write_step(k, x[k], u[k] if k < T else None, rho[k], gamma[k], rho_max)
    return w.path

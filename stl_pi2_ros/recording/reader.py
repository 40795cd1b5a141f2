"""Reading an episode file back into a ``Scene`` and an ``Episode``."""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ..errors import RecordingError
from .episode import Episode, Scene, stamp_ns


def _open_reader(f):
    return make_reader(f)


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


def _wanted(topic: str, samples: bool) -> bool:
    """Tell whether ``read_episode`` decodes ``topic``.

    Not the derived topics (paths, scene markers, the sample cloud's markers), and the sample
    paths only if ``samples``.
    """
    if topic.endswith("/path") or topic.startswith("/scene"):
        return False
    return samples or not topic.startswith("/samples/")


def _decode(reader, samples: bool):
    """``(channel, message, decoded)`` of the wanted topics; the others are never decoded."""
    factory = DecoderFactory()
    decoders: dict[int, Any] = {}
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        if not _wanted(channel.topic, samples):
            continue
        dec = decoders.get(channel.id)
        if dec is None:
            dec = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
        yield channel, message, dec(message.data)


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
        Decode the sample cloud (default True; it dominates the read time). With False
        its messages are skipped undecoded.

    Returns
    -------
    scene : Scene
    episode : Episode
        ``samples_x`` (or None) is on the time grid of the recorded sample
        paths (:func:`sample_indices`); None if ``samples`` is False.

    Raises
    ------
    RecordingError
        If the file is not an MCAP file or lacks the episode information.
    """
    try:
        with open(path, "rb") as f:
            reader = _open_reader(f)
            info = _read_info(reader)
            msgs = []
            for channel, message, decoded in _decode(reader, samples):
                if info is None and channel.topic == "/episode/info":
                    info = json.loads(decoded.data)
                msgs.append((channel.topic, message.log_time, message.sequence, decoded))
    except RecordingError:
        raise
    except Exception as exc:                  # mcap raises its own types (InvalidMagic, ...)
        raise RecordingError(f"{path}: not a readable MCAP file ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())})") from None
    if info is None:
        raise RecordingError(
            f"{path}: no episode information (not written by stl_pi2_ros.recording?)")
    scene = Scene.from_dict(info["scene"])
    dt = float(info["dt"])
    R, mm = scene.n_robots, scene.n_subtasks
    idx_robot = {}
    for i, r in enumerate(scene.robot_names):
        idx_robot[f"/{r}/pose"] = ("pose", i)
        idx_robot[f"/{r}/cmd_vel"] = ("cmd", i)
        idx_robot[f"/samples/{r}"] = ("samples", i)
    for i, name in enumerate(scene.subtask_names):
        idx_robot[f"/stl/{name}/funnel"] = ("funnel", i)
    idx_robot["/stl/robustness"] = ("rob", 0)

    def k_of(t_ns: int) -> int:
        k = int(round(t_ns / (dt * 1e9)))
        if stamp_ns(k, dt) != t_ns:
            raise RecordingError(f"{path}: stamp {t_ns} ns is not on the dt={dt} grid")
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

"""Slow, obvious reference of the episode messages: rosbags message objects and rosbags'
``serialize_cdr``, as the writer built them before ``stl_pi2_ros.recording.cdr``.

``stl_pi2_ros.recording.cdr`` must give the same bytes (``test_recording_cdr.py``):

* one function per ``cdr`` function, same signature, building the message objects;
* ``ReferenceEpisodeWriter`` / ``write_episode_reference``: the writer with the message code
  it had before (objects per message, the per-rollout loops), to compare whole files.
"""

from __future__ import annotations

import numpy as np

from stl_pi2_ros.recording import EpisodeWriter
from stl_pi2_ros.recording.display import due
from stl_pi2_ros.recording.episode import _as_int, sample_indices, stamp_ns
from stl_pi2_ros.recording.messages import (MARKER_LINE_STRIP, QOS_LATCHED, T_F64A, T_MARKERS,
                                            T_PATH, T_POSE, T_TWIST, T_VEC3, Msgs)
from stl_pi2_ros.recording.writer import _validate_episode, _vec

_M = None


def _m() -> Msgs:
    global _M
    if _M is None:
        _M = Msgs()
    return _M


def _ser(msg, typename: str) -> bytes:
    return bytes(_m().ts.serialize_cdr(msg, typename))


def _header(t_ns: int, frame_id: str):
    m = _m()
    return m.Header(stamp=m.Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000),
                    frame_id=frame_id)


def _pose_stamped(t_ns, frame_id, x, y, qz, qw):
    m = _m()
    return m.PoseStamped(header=_header(t_ns, frame_id), pose=m.Pose(
        position=m.Point(x=float(x), y=float(y), z=0.0),
        orientation=m.Quaternion(x=0.0, y=0.0, z=float(qz), w=float(qw))))


# ----------------------------------------------------------------------------- per message
def pose_stamped_cdr(t_ns, frame_id, x, y, qz, qw) -> bytes:
    return _ser(_pose_stamped(t_ns, frame_id, x, y, qz, qw), T_POSE)


def twist_stamped_cdr(t_ns, frame_id, linear, angular) -> bytes:
    m = _m()
    return _ser(m.TwistStamped(header=_header(t_ns, frame_id), twist=m.Twist(
        linear=m.Vector3(x=linear[0], y=linear[1], z=linear[2]),
        angular=m.Vector3(x=angular[0], y=angular[1], z=angular[2]))), T_TWIST)


def vector3_stamped_cdr(t_ns, frame_id, x, y, z) -> bytes:
    m = _m()
    return _ser(m.Vector3Stamped(header=_header(t_ns, frame_id), vector=m.Vector3(x=x, y=y, z=z)),
                T_VEC3)


def float64_multiarray_cdr(dims, data_offset, data) -> bytes:
    m = _m()
    layout = m.Layout(dim=[m.Dim(label=lb, size=sz, stride=st) for lb, sz, st in dims],
                      data_offset=data_offset)
    return _ser(m.F64A(layout=layout, data=np.array(data, dtype=np.float64)), T_F64A)


def path_cdr(stamp_ns, frame_id, stamps_ns, x, y, qz=0.0, qw=1.0) -> bytes:
    k = len(x)
    qz, qw = np.broadcast_to(qz, (k,)), np.broadcast_to(qw, (k,))
    poses = [_pose_stamped(int(stamps_ns[j]), frame_id, x[j], y[j], qz[j], qw[j])
             for j in range(k)]
    return _ser(_m().Path(header=_header(stamp_ns, frame_id), poses=poses), T_PATH)


def line_strips_cdr(frame_id, ns, ids, x, y, scale_x, rgba) -> bytes:
    m = _m()
    markers = []
    for s in range(len(ns)):
        mk = m.marker(ns[s], ids[s], MARKER_LINE_STRIP, scale=(scale_x, 0.0, 0.0), rgba=rgba,
                      points=[m.Point(x=float(a), y=float(b), z=0.0) for a, b in zip(x[s], y[s])])
        mk.header = _header(0, frame_id)                 # Msgs.marker stamps 'world'
        mk.texture.header = _header(0, frame_id)
        markers.append(mk)
    return _ser(m.MarkerArray(markers=markers), T_MARKERS)


# ----------------------------------------------------------------------------- whole episodes
class ReferenceEpisodeWriter(EpisodeWriter):
    """``EpisodeWriter`` with the message code it had before ``cdr``: rosbags objects."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._pose_msgs = [[] for _ in self.scene.robot_names]

    def write_step(self, k, x_k, u_k, rho_k, gamma_k, rho_max):
        self._check_open()
        k = _as_int(k, "k")
        assert k == self._next_k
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
            for i, p in enumerate(self._track.add(t, x_k, u_k)):
                pose = m.pose(p)
                self._pose_msgs[i].append(pose)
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
            if due(k, self.path_stride):
                self._write_paths()

    def _write_paths(self):
        k = self._next_k - 1
        t = stamp_ns(k, self.dt)
        for i in range(self.scene.n_robots):
            poses = self._pose_msgs[i]
            sel = [poses[j] for j in self._track.path_indices(i)]
            self._add(self._ch_path[i], t, self._m.Path(
                header=self._m.header(t), poses=sel), T_PATH)
        self._last_path_k = k

    def write_samples(self, samples_x, *, stride=1):
        self._check_open()
        assert not self._samples_written
        s = np.asarray(samples_x, dtype=np.float64)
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
                    self._add(self._ch_samples[i], 0, m.Path(
                        header=m.header(0), poses=poses), T_PATH)
            strips = []
            for i in range(self.scene.n_robots):
                for j in range(s.shape[0]):
                    pts = [m.Point(x=float(s[j, k, 2 * i]), y=float(s[j, k, 2 * i + 1]), z=0.0)
                           for k in idx]
                    strips.append(m.marker(f"samples/{self.scene.robot_names[i]}", j,
                                           MARKER_LINE_STRIP, scale=(0.01, 0.0, 0.0),
                                           rgba=(0.5, 0.5, 0.5, 0.35), points=pts))
            ch = self._channel("/scene/samples", T_MARKERS, QOS_LATCHED)
            self._add(ch, 0, m.MarkerArray(markers=strips), T_MARKERS)
            self._samples_written = True


def write_episode_reference(path, scene, episode, *, sample_stride=1, path_stride=10,
                            path_max_poses=250):
    """``recording.write_episode`` through ``ReferenceEpisodeWriter``."""
    _validate_episode(scene, episode)
    x = np.asarray(episode.x, dtype=np.float64)
    u = np.asarray(episode.u, dtype=np.float64)
    rho = np.asarray(episode.rho_psi, dtype=np.float64)
    gamma = np.asarray(episode.gamma, dtype=np.float64)
    rho_max = np.asarray(episode.rho_max, dtype=np.float64)
    T = x.shape[0] - 1
    with ReferenceEpisodeWriter(path, scene, episode.metadata, dt=episode.dt,
                                path_stride=path_stride, path_max_poses=path_max_poses) as w:
        if episode.samples_x is not None:
            w.write_samples(episode.samples_x, stride=sample_stride)
        for k in range(T + 1):
            w.write_step(k, x[k], u[k] if k < T else None, rho[k], gamma[k], rho_max)
    return w.path

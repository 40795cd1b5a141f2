"""CDR bytes of the episode's bulky and per-step messages, written directly (numpy, ``struct``).

Building ``rosbags`` message objects and serialising them with its pure-Python
``serialize_cdr`` cost ~1 s per episode, most of it for ``nav_msgs/Path`` messages of hundreds
of poses. The functions here write the same bytes from arrays: a ``Path``'s poses are one
numpy structured array (vectorised over the poses, and over the paths of a sample cloud),
fixed-size runs of fields are one ``struct.Struct`` (cached per layout).

The encoding is what ``rosbags`` writes for ROS 2 (and rclpy, see
``test_recording.test_cdr_bytes_match_rclpy``): plain CDR (XCDR1), little endian, after the
4-byte encapsulation header ``00 01 00 00``. Offsets count from the end of that header; each
primitive is aligned to its size (int32/uint32/float32: 4, float64: 8, bool/uint8: 1) with zero
padding; a string is a uint32 length (including the NUL), its UTF-8 bytes and a NUL; a sequence
is a uint32 count and its elements (a sequence of float64 is aligned to 8 only when not empty).
A ``builtin_interfaces/Time`` of ``t`` ns is ``sec = t // 10**9`` (int32) and
``nanosec = t % 10**9`` (uint32), as ``messages.Msgs.header`` builds it.

Poses are planar: ``position = (x, y, 0)``, ``orientation = (0, 0, qz, qw)``.

The reference is ``rosbags``' ``serialize_cdr`` of the message objects ``messages.Msgs``
builds (``test/reference_recording.py``; ``test_recording_cdr`` compares the bytes,
property-tested, and whole episode files).
"""

from __future__ import annotations

import struct
from functools import lru_cache

import numpy as np

from ..errors import RecordingError

#: CDR encapsulation header: representation CDR_LE (0x0001), options 0.
ENCAPSULATION = b"\x00\x01\x00\x00"
_NS = 1_000_000_000
_I32 = (-(2**31), 2**31 - 1)
_U32 = struct.Struct("<I")


def _align(pos: int, n: int) -> int:
    return pos + (-pos % n)


class _Run:
    """A run of fixed-size CDR fields starting at CDR offset ``pos``, as a ``struct`` format.

    Each primitive is aligned to its size relative to the CDR origin (padding ``x``: zero
    bytes); ``end`` is the offset after the run.
    """

    _SIZE = {"i": 4, "I": 4, "f": 4, "d": 8, "?": 1}

    def __init__(self, pos: int) -> None:
        self.end = pos
        self._fmt = ["<"]
        self._struct: struct.Struct | None = None

    def prim(self, code: str, count: int = 1) -> "_Run":
        size = self._SIZE[code]
        pad = -self.end % size
        if pad:
            self._fmt.append(f"{pad}x")
        self._fmt.append(f"{count}{code}")
        self.end += pad + size * count
        return self

    def string(self, nbytes: int) -> "_Run":
        """A string of ``nbytes`` UTF-8 bytes: packed as (length + 1, bytes); NUL added."""
        self.prim("I")
        self._fmt.append(f"{nbytes + 1}s")
        self.end += nbytes + 1
        return self

    def header(self, frame_nbytes: int) -> "_Run":
        """``std_msgs/Header``: (sec, nanosec, length + 1, frame bytes)."""
        return self.prim("i").prim("I").string(frame_nbytes)

    def struct(self) -> struct.Struct:
        """The ``struct.Struct`` of the run (built once: runs are cached and not extended)."""
        if self._struct is None:
            self._struct = struct.Struct("".join(self._fmt))
        return self._struct


def _sec_nsec(t_ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(t_ns), _NS)
    if not _I32[0] <= sec <= _I32[1]:
        raise RecordingError(
            f"stamp {t_ns} ns does not fit a builtin_interfaces/Time (int32 seconds)")
    return sec, nsec


def _encode(s: str) -> bytes:
    return s.encode()


# ----------------------------------------------------------------------------- one-struct messages
@lru_cache(maxsize=None)
def _stamped(frame_nbytes: int, n_f64: int) -> struct.Struct:
    """Header then ``n_f64`` float64 (PoseStamped: 7, TwistStamped: 6, Vector3Stamped: 3)."""
    return _Run(0).header(frame_nbytes).prim("d", n_f64).struct()


def pose_stamped_cdr(t_ns: int, frame_id: str, x: float, y: float, qz: float, qw: float) -> bytes:
    """``geometry_msgs/PoseStamped`` of a planar pose (see the module docstring)."""
    fb = _encode(frame_id)
    sec, nsec = _sec_nsec(t_ns)
    return ENCAPSULATION + _stamped(len(fb), 7).pack(
        sec, nsec, len(fb) + 1, fb, x, y, 0.0, 0.0, 0.0, qz, qw)


def twist_stamped_cdr(t_ns: int, frame_id: str, linear: tuple[float, float, float],
                      angular: tuple[float, float, float]) -> bytes:
    """``geometry_msgs/TwistStamped``."""
    fb = _encode(frame_id)
    sec, nsec = _sec_nsec(t_ns)
    return ENCAPSULATION + _stamped(len(fb), 6).pack(sec, nsec, len(fb) + 1, fb, *linear, *angular)


def vector3_stamped_cdr(t_ns: int, frame_id: str, x: float, y: float, z: float) -> bytes:
    """``geometry_msgs/Vector3Stamped``."""
    fb = _encode(frame_id)
    sec, nsec = _sec_nsec(t_ns)
    return ENCAPSULATION + _stamped(len(fb), 3).pack(sec, nsec, len(fb) + 1, fb, x, y, z)


@lru_cache(maxsize=None)
def _f64a_head(label_nbytes: tuple[int, ...]) -> _Run:
    """Float64MultiArray up to ``len(data)``: dims (label, size, stride), data_offset."""
    run = _Run(0).prim("I")
    for nb in label_nbytes:
        run.string(nb).prim("I", 2)
    return run.prim("I", 2)


def float64_multiarray_cdr(dims: list[tuple[str, int, int]], data_offset: int, data) -> bytes:
    """``std_msgs/Float64MultiArray``: ``dims`` as (label, size, stride), ``data`` (n,) float64."""
    data = np.ascontiguousarray(data, dtype="<f8").reshape(-1)
    labels = [_encode(label) for label, _, _ in dims]
    args: list = [len(dims)]
    for lb, (_, size, stride) in zip(labels, dims):
        args += [len(lb) + 1, lb, size, stride]
    head = _f64a_head(tuple(len(lb) for lb in labels))
    out = ENCAPSULATION + head.struct().pack(*args, data_offset, data.size)
    if data.size:
        out += bytes(-head.end % 8) + data.tobytes()
    return out


# ----------------------------------------------------------------------------- nav_msgs/Path
def _pose_dtype(start: int, frame_nbytes: int) -> np.dtype:
    """One ``PoseStamped`` at CDR offset ``start`` (4-aligned): its fields, offsets relative."""
    off = _align(start + 12 + frame_nbytes + 1, 8) - start
    return np.dtype({
        "names": ["sec", "nsec", "flen", "frame", "xyz", "q"],
        "formats": ["<i4", "<u4", "<u4", f"S{frame_nbytes + 1}", ("<f8", (3,)), ("<f8", (4,))],
        "offsets": [0, 4, 8, 12, off, off + 24],
        "itemsize": off + 56,
    })


@lru_cache(maxsize=None)
def _path_dtype(frame_nbytes: int, k: int) -> np.dtype:
    """A whole serialised ``nav_msgs/Path`` of ``k`` poses (encapsulation header included).

    The first pose starts right after the pose count (4-aligned, maybe not 8-aligned), every
    later one after a float64, so 8-aligned: ``p0`` and ``rest`` have their own layouts.
    """
    names, formats, offsets = ["enc", "sec", "nsec", "flen", "frame", "count"], \
        ["V4", "<i4", "<u4", "<u4", f"S{frame_nbytes + 1}", "<u4"], [0, 4, 8, 12, 16]
    pos = _align(12 + frame_nbytes + 1, 4)                      # CDR offset of the pose count
    offsets.append(4 + pos)
    pos += 4
    if k >= 1:
        dt0 = _pose_dtype(pos, frame_nbytes)
        names.append("p0"), formats.append(dt0), offsets.append(4 + pos)
        pos += dt0.itemsize
    if k >= 2:
        dt1 = _pose_dtype(pos, frame_nbytes)                    # pos is 8-aligned here
        names.append("rest"), formats.append((dt1, (k - 1,))), offsets.append(4 + pos)
        pos += (k - 1) * dt1.itemsize
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": 4 + pos})


def _split_stamps(stamps_ns) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(stamps_ns)
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise RecordingError(f"stamps must be integer nanoseconds, got dtype {t.dtype}")
    t = t.astype(np.int64)
    sec, nsec = np.divmod(t, _NS)
    if sec.size and (sec.min() < _I32[0] or sec.max() > _I32[1]):
        raise RecordingError("a stamp does not fit a builtin_interfaces/Time (int32 seconds)")
    return sec, nsec


def _fill_poses(p, sec, nsec, fb: bytes, x, y, qz, qw) -> None:
    p["sec"], p["nsec"] = sec, nsec
    p["flen"], p["frame"] = len(fb) + 1, fb
    xyz, q = p["xyz"], p["q"]
    xyz[..., 0], xyz[..., 1], xyz[..., 2] = x, y, 0.0
    q[..., 0], q[..., 1], q[..., 2], q[..., 3] = 0.0, 0.0, qz, qw


def paths_cdr(stamp_ns: int, frame_id: str, stamps_ns, x, y, qz=0.0, qw=1.0) -> np.ndarray:
    """``P`` serialised ``nav_msgs/Path`` messages of ``k`` planar poses each, at once.

    Parameters
    ----------
    stamp_ns : int
        Header stamp of every path [ns].
    frame_id : str
        Frame of the paths and of their poses.
    stamps_ns : array_like of int, shape (k,) or (P, k)
        Pose stamps [ns].
    x, y : array_like, shape (P, k)
        Pose positions [m].
    qz, qw : array_like, broadcastable to (P, k)
        Orientation quaternion's z and w (default identity).

    Returns
    -------
    numpy.ndarray of uint8, shape (P, nbytes)
        Row ``j`` is the CDR message (encapsulation header included) of path ``j``.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or y.shape != x.shape:
        raise RecordingError(f"x and y must have one shape (P, k), got {x.shape} and {y.shape}")
    P, k = x.shape
    fb = _encode(frame_id)
    t = np.broadcast_to(np.asarray(stamps_ns), (P, k))
    sec, nsec = _split_stamps(t)
    qz = np.broadcast_to(np.asarray(qz, dtype=np.float64), (P, k))
    qw = np.broadcast_to(np.asarray(qw, dtype=np.float64), (P, k))
    h_sec, h_nsec = _sec_nsec(stamp_ns)
    out = np.zeros(P, dtype=_path_dtype(len(fb), k))
    out["enc"] = ENCAPSULATION
    out["sec"], out["nsec"], out["flen"], out["frame"] = h_sec, h_nsec, len(fb) + 1, fb
    out["count"] = k
    if k >= 1:
        _fill_poses(out["p0"], sec[:, 0], nsec[:, 0], fb, x[:, 0], y[:, 0], qz[:, 0], qw[:, 0])
    if k >= 2:
        _fill_poses(out["rest"], sec[:, 1:], nsec[:, 1:], fb,
                    x[:, 1:], y[:, 1:], qz[:, 1:], qw[:, 1:])
    return out.view(np.uint8).reshape(P, out.dtype.itemsize)


def path_cdr(stamp_ns: int, frame_id: str, stamps_ns, x, y, qz=0.0, qw=1.0) -> bytes:
    """One ``nav_msgs/Path`` of planar poses: ``stamps_ns, x, y (k,)``; see :func:`paths_cdr`."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return paths_cdr(stamp_ns, frame_id, stamps_ns, x[None], y[None], qz, qw)[0].tobytes()


# ----------------------------------------------------------------------------- visualization_msgs
#: ``visualization_msgs/Marker`` type LINE_STRIP and action ADD.
_LINE_STRIP, _ADD = 4, 0


@lru_cache(maxsize=None)
def _marker_head(start: int, frame_nbytes: int, ns_nbytes: int) -> _Run:
    """Marker fields from ``header`` to the ``points`` count, at CDR offset ``start``."""
    return (_Run(start).header(frame_nbytes).string(ns_nbytes)
            .prim("i", 3)               # id, type, action
            .prim("d", 7)               # pose
            .prim("d", 3)               # scale
            .prim("f", 4)               # color
            .prim("i").prim("I")        # lifetime
            .prim("?")                  # frame_locked
            .prim("I"))                 # len(points)


@lru_cache(maxsize=None)
def _marker_tail(start: int, frame_nbytes: int, text_nbytes: int) -> _Run:
    """Marker fields after ``points``, all empty but ``texture.header`` and ``text``."""
    return (_Run(start).prim("I")                               # colors: []
            .string(0)                                          # texture_resource
            .header(frame_nbytes).string(0).prim("I")           # texture: header, format, data
            .prim("I")                                          # uv_coordinates: []
            .string(text_nbytes)                                # text
            .string(0)                                          # mesh_resource
            .string(0).prim("I")                                # mesh_file: filename, data
            .prim("?"))                                         # mesh_use_embedded_materials


def line_strips_cdr(frame_id: str, ns: list[str], ids, x, y, scale_x: float,
                    rgba: tuple[float, float, float, float]) -> bytes:
    """A ``visualization_msgs/MarkerArray`` of ``S`` LINE_STRIP markers of ``k`` points.

    Marker ``s`` has namespace ``ns[s]``, id ``ids[s]``, header stamp 0, identity pose,
    scale ``(scale_x, 0, 0)``, colour ``rgba``, lifetime 0, points ``(x[s], y[s], 0)``; all
    else empty or false, as ``messages.Msgs.marker`` builds it (texture header: stamp 0).

    Parameters
    ----------
    frame_id : str
    ns : list of str, length S
    ids : array_like of int, shape (S,)
    x, y : array_like, shape (S, k)
        Point coordinates [m].
    scale_x : float
        Line width [m].
    rgba : tuple of 4 float
        Colour (float32 each).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or y.shape != x.shape or len(ns) != x.shape[0] or len(ids) != x.shape[0]:
        raise RecordingError(f"line strips: ns ({len(ns)}), ids ({len(ids)}), x {x.shape} "
                             f"and y {y.shape} must describe (S, k) points")
    S, k = x.shape
    pts = np.zeros((S, k, 3), dtype="<f8")
    pts[..., 0], pts[..., 1] = x, y
    fb = _encode(frame_id)
    parts = [ENCAPSULATION, _U32.pack(S)]
    pos = 4
    for s in range(S):
        nb = _encode(ns[s])
        head = _marker_head(pos % 8, len(fb), len(nb))
        parts.append(head.struct().pack(
            0, 0, len(fb) + 1, fb, len(nb) + 1, nb, int(ids[s]), _LINE_STRIP, _ADD,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, scale_x, 0.0, 0.0, *rgba, 0, 0, False, k))
        pos += head.end - pos % 8
        if k:
            pad = -pos % 8
            parts.append(bytes(pad))
            parts.append(pts[s].tobytes())
            pos += pad + 24 * k
        tail = _marker_tail(pos % 8, len(fb), 0)
        parts.append(tail.struct().pack(0, 1, b"", 0, 0, len(fb) + 1, fb, 1, b"", 0, 0,
                                        1, b"", 1, b"", 1, b"", 0, False))
        pos += tail.end - pos % 8
    return b"".join(parts)

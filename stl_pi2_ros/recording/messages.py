"""ROS 2 Jazzy message types, QoS metadata and message builders of an episode file.

Messages are ``rosbags`` Jazzy typestore objects, serialised to CDR by ``rosbags``; the bytes
equal rclpy's (``test_recording.test_cdr_bytes_match_rclpy``). No ROS installation is needed.
The writer builds objects only for the messages written once (``/episode/info``, ``/scene``);
every other message it writes as bytes (``cdr``), equal to rosbags' of the objects built here
(the reference, ``test/reference_recording.py``).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError

#: The ROS 2 distribution whose message definitions and bag format the files follow.
ROS_DISTRO = "jazzy"
#: Name of the MCAP metadata record in which rosbag2 keeps ``ROS_DISTRO``.
ROSBAG2_METADATA = "rosbag2"
#: ``serialized_metadata`` of that record: a ``rosbag2_storage::BagMetadata`` in YAML, version 9
#: (Jazzy), as rosbag2's MCAP storage writes it on close. Its reader takes the message count,
#: times, topics and file paths from the MCAP summary and replaces these placeholders, so only
#: the version, the storage, the (absent) compression and the distro carry information.
ROSBAG2_SERIALIZED_METADATA = (
    "version: 9\n"
    "storage_identifier: mcap\n"
    "duration:\n  nanoseconds: 0\n"
    "starting_time:\n  nanoseconds_since_epoch: 0\n"
    "message_count: 0\n"
    "topics_with_message_count: []\n"
    'compression_format: ""\n'
    'compression_mode: ""\n'
    "relative_file_paths: []\n"
    "files: []\n"
    "custom_data: {}\n"
    f"ros_distro: {ROS_DISTRO}\n")
#: Frame of every message.
FRAME_ID = "world"
#: ``RMW_DURATION_INFINITE`` as rosbag2 writes it (sec, nsec).
_INFINITE = (9223372036, 854775807)
_NS = 1_000_000_000

#: ``visualization_msgs/Marker`` types and the action used (the message's own constants).
MARKER_LINE_STRIP = 4
MARKER_LINE_LIST = 5
MARKER_CYLINDER = 3
MARKER_TEXT_VIEW_FACING = 9
MARKER_ADD = 0

#: Colour (r, g, b, a) of each disc kind (``episode.DISC_KINDS``) and the discs' height (m).
DISC_RGBA = {
    "goal": (0.10, 0.70, 0.20, 0.45),
    "obstacle": (0.85, 0.10, 0.10, 0.60),
    "region": (0.20, 0.40, 0.90, 0.30),
}
DISC_HEIGHT = 0.02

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
    "/stl/<subtask>/funnel": T_VEC3,
    "/samples/<robot>": T_PATH,
    "/scene": T_MARKERS,
    "/episode/info": T_STRING,
}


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
        raise ConfigError(f"unknown reliability {reliability!r}")
    if durability not in ("volatile", "transient_local"):
        raise ConfigError(f"unknown durability {durability!r}")
    if history not in ("keep_last", "keep_all"):
        raise ConfigError(f"unknown history {history!r}")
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


def typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class Msgs:
    """Builders of rosbags Jazzy message objects."""

    def __init__(self) -> None:
        ts = typestore()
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

    def pose(self, p):
        """``PoseStamped`` of a ``display.Pose2D``."""
        qx, qy, qz, qw = p.quaternion
        return self.PoseStamped(
            header=self.header(p.t_ns),
            pose=self.Pose(position=self.Point(x=p.x, y=p.y, z=0.0),
                           orientation=self.Quaternion(x=qx, y=qy, z=qz, w=qw)),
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
            action=MARKER_ADD,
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

"""Tests of stl_pi2_ros.recording: MCAP round trip with two independent readers,
ROS 2 (Jazzy) conventions, interruption safety, recording policy.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from stl_pi2_ros.recording import (
    Disc,
    Episode,
    EpisodeWriter,
    Scene,
    episode_path,
    format_inspection,
    inspect,
    inspect_main,
    read_episode,
    sample_indices,
    should_record,
    stamp_ns,
    write_episode,
)

REPO = Path(__file__).resolve().parents[1]
R, T, M, N = 3, 50, 3, 5
DT = 0.1
ROBOTS = ("robot1", "robot2", "robot3")


@pytest.fixture(scope="module")
def typestore():
    return get_typestore(Stores.ROS2_JAZZY)


def make_scene() -> Scene:
    return Scene(
        robot_names=ROBOTS,
        discs=(
            Disc((2.0, 4.2), 0.1, "goal", "goal 1"),
            Disc((3.0, 4.2), 0.1, "goal", "goal 2"),
            Disc((2.5, 2.5), 1.2, "obstacle", "obstacle"),
        ),
        links=((0, 1), (1, 2)),
        subtask_labels=(
            "F[0,7] G[0,inf] (|p1 - (2.0, 4.2)| <= 0.1)",
            "F[0,7] G[0,inf] (|p2 - (3.0, 4.2)| <= 0.1)",
            "G[0,inf] (|p1 - p2| <= 1.1)",
        ),
        task_label="phi1 & phi2 & phi3",
    )


def make_episode(rng: np.random.Generator, *, samples: bool = True) -> Episode:
    return Episode(
        dt=DT,
        x=rng.normal(size=(T + 1, 2 * R)),
        u=rng.normal(size=(T, 2 * R)),
        rho_psi=rng.normal(size=(T + 1, M)),
        gamma=rng.normal(size=(T + 1, M)),
        rho_max=rng.uniform(0.1, 1.0, size=M),
        samples_x=rng.normal(size=(N, T + 1, 2 * R)) if samples else None,
        metadata={"scenario": "synthetic", "stl": "phi1 & phi2 & phi3", "seed": 7, "iteration": 3,
                  "cost": 1.25, "robustness": -0.5, "lam": 2.0, "base_law": "ppc",
                  "version": "0.1.0"},
    )


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    rng = np.random.default_rng(20240613)
    scene, ep = make_scene(), make_episode(rng)
    path = tmp_path_factory.mktemp("rec") / "episodes" / "iter_003.mcap"
    out = write_episode(path, scene, ep)
    return out, scene, ep


def expected_counts() -> dict[str, int]:
    n_path = len(range(0, T + 1, 10)) + (0 if T % 10 == 0 else 1)
    counts = {"/episode/info": 1, "/scene": 1, "/scene/samples": 1, "/stl/robustness": T + 1}
    for r in ROBOTS:
        counts |= {f"/{r}/pose": T + 1, f"/{r}/cmd_vel": T,
                   f"/{r}/path": n_path, f"/samples/{r}": N}
    for i in range(M):
        counts[f"/stl/phi{i + 1}/funnel"] = T + 1
    return counts


def quat_yaw(q) -> float:
    assert abs(q.x) < 1e-15 and abs(q.y) < 1e-15
    return 2.0 * math.atan2(q.z, q.w)


# ----------------------------------------------------------------------------- reader (a)
def test_mcap_reader_roundtrip_exact(written):
    path, scene, ep = written
    counts: dict[str, int] = {}
    poses = np.full((T + 1, 2 * R), np.nan)
    cmds = np.full((T, 2 * R), np.nan)
    rho = np.full((T + 1, M), np.nan)
    funnel = np.full((T + 1, M, 3), np.nan)
    samples = {r: [] for r in ROBOTS}
    paths = {r: [] for r in ROBOTS}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        assert "stl_pi2_ros" in header.library
        summary = reader.get_summary()
        for ch in summary.channels.values():
            sc = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "cdr"
            assert sc.encoding == "ros2msg"
            assert "offered_qos_profiles" in ch.metadata
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        chunk_compression = {ci.compression for ci in summary.chunk_indexes}
        assert chunk_compression == {"zstd"}
        for schema, channel, message, msg in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            assert message.log_time == message.publish_time
            k = round(message.log_time / (DT * 1e9))
            if hasattr(msg, "header"):
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                assert stamp == message.log_time, topic
                assert msg.header.frame_id == "world"
            parts = topic.split("/")
            if parts[-1] == "pose":
                i = ROBOTS.index(parts[1])
                poses[k, 2 * i:2 * i + 2] = msg.pose.position.x, msg.pose.position.y
                assert msg.pose.position.z == 0.0
                if k < T and np.hypot(*ep.u[k, 2 * i:2 * i + 2]) > 1e-12:
                    assert math.isclose(quat_yaw(msg.pose.orientation),
                                        math.atan2(ep.u[k, 2 * i + 1], ep.u[k, 2 * i]),
                                        abs_tol=1e-12)
            elif parts[-1] == "cmd_vel":
                i = ROBOTS.index(parts[1])
                cmds[k, 2 * i:2 * i + 2] = msg.twist.linear.x, msg.twist.linear.y
            elif topic == "/stl/robustness":
                assert [d.label for d in msg.layout.dim] == ["subtask"]
                assert msg.layout.dim[0].size == M
                rho[k] = msg.data
            elif parts[-1] == "funnel":
                i = int(parts[2][3:]) - 1
                funnel[k, i] = msg.vector.x, msg.vector.y, msg.vector.z
            elif parts[1] == "samples":
                assert message.log_time == 0
                samples[parts[2]].append([(p.pose.position.x, p.pose.position.y)
                                         for p in msg.poses])
                for j, p in enumerate(msg.poses):
                    assert p.header.stamp.sec * 10**9 + p.header.stamp.nanosec == stamp_ns(j, DT)
            elif parts[-1] == "path":
                paths[parts[1]].append((k, msg))
            elif topic == "/episode/info":
                info = json.loads(msg.data)
                assert info["metadata"] == ep.metadata
                assert info["dt"] == DT
                assert info["scene"]["subtask_labels"] == list(scene.subtask_labels)
            elif topic == "/scene":
                types = [mk.type for mk in msg.markers]
                assert types.count(3) == len(scene.discs)          # CYLINDER
                assert 5 in types                                  # LINE_LIST links
                assert 9 in types                                  # TEXT_VIEW_FACING
                for mk in msg.markers:
                    assert mk.header.frame_id == "world"
                cyl = [mk for mk in msg.markers if mk.type == 3]
                for mk, d in zip(cyl, scene.discs):
                    assert (mk.pose.position.x, mk.pose.position.y) == d.center
                    assert mk.scale.x == 2 * d.radius
                links = next(mk for mk in msg.markers if mk.type == 5)
                assert len(links.points) == 2 * len(scene.links)
                assert links.points[0].x == ep.x[0, 0]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert counts == expected_counts()
    np.testing.assert_array_equal(poses, ep.x)       # exact float64 round trip
    np.testing.assert_array_equal(cmds, ep.u)
    np.testing.assert_array_equal(rho, ep.rho_psi)
    np.testing.assert_array_equal(funnel[..., 0], ep.rho_psi)
    np.testing.assert_array_equal(funnel[..., 1], ep.gamma)
    np.testing.assert_array_equal(funnel[..., 2], np.broadcast_to(ep.rho_max, (T + 1, M)))
    for i, r in enumerate(ROBOTS):
        np.testing.assert_array_equal(np.array(samples[r]), ep.samples_x[:, :, 2 * i:2 * i + 2])
        ks = [k for k, _ in paths[r]]
        assert ks == list(range(0, T + 1, 10))
        k_last, last = paths[r][-1]
        got = np.array([(p.pose.position.x, p.pose.position.y) for p in last.poses])
        np.testing.assert_array_equal(got, ep.x[: k_last + 1, 2 * i:2 * i + 2])
    assert json.loads(metadata["episode"]["metadata"]) == ep.metadata


def test_schemas_are_full_jazzy_definitions(written, typestore):
    path, _, _ = written
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    by_name = {s.name: s.data.decode() for s in summary.schemas.values()}
    assert set(by_name) == {
        "geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Path", "geometry_msgs/msg/TwistStamped",
        "std_msgs/msg/Float64MultiArray", "geometry_msgs/msg/Vector3Stamped",
        "visualization_msgs/msg/MarkerArray", "std_msgs/msg/String",
    }
    pose = by_name["geometry_msgs/msg/PoseStamped"]
    assert "MSG: geometry_msgs/Pose" in pose and "MSG: std_msgs/Header" in pose
    assert "MSG: builtin_interfaces/Time" in pose
    assert "MSG: geometry_msgs/Twist" in by_name["geometry_msgs/msg/TwistStamped"]
    assert "MSG: visualization_msgs/Marker" in by_name["visualization_msgs/msg/MarkerArray"]
    assert "MSG: geometry_msgs/PoseStamped" in by_name["nav_msgs/msg/Path"]
    for name, text in by_name.items():
        assert text == typestore.generate_msgdef(name, ros_version=2)[0]


def test_qos_metadata(written):
    path, _, _ = written
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    qos = {ch.topic: ch.metadata["offered_qos_profiles"] for ch in summary.channels.values()}
    for topic in ("/scene", "/scene/samples", "/episode/info"):
        assert "durability: transient_local" in qos[topic]
        assert "reliability: reliable" in qos[topic]
    for topic in ("/robot1/pose", "/robot2/path", "/stl/robustness", "/stl/phi3/funnel",
                  "/samples/robot1"):
        assert "durability: volatile" in qos[topic]
        assert "history: keep_last" in qos[topic]
    text = qos["/robot1/pose"]
    for key in ("history", "depth", "reliability", "durability", "deadline", "lifespan",
                "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"):
        assert f"{key}:" in text
    # exactly the layout of rosbag2 Jazzy's YAML::Dump (version-9, block style)
    assert text.startswith("- history: keep_last\n  depth: 10\n  reliability: reliable\n")
    assert "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n" in text


# ----------------------------------------------------------------------------- reader (b)
def test_rosbags_anyreader_roundtrip(written, typestore):
    path, scene, ep = written
    counts: dict[str, int] = {}
    poses = np.full((T + 1, 2 * R), np.nan)
    cmds = np.full((T, 2 * R), np.nan)
    samples = {r: [] for r in ROBOTS}
    with AnyReader([path], default_typestore=typestore) as reader:
        for conn in reader.connections:
            (q,) = conn.ext.offered_qos_profiles
            if conn.topic in ("/scene", "/scene/samples", "/episode/info"):
                assert q.durability.name == "TRANSIENT_LOCAL"
            else:
                assert q.durability.name == "VOLATILE"
            assert q.reliability.name == "RELIABLE"
            assert conn.ext.serialization_format == "cdr"
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if hasattr(msg, "header"):
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t_ns
                assert msg.header.frame_id == "world"
            k = round(t_ns / (DT * 1e9))
            parts = conn.topic.split("/")
            if parts[-1] == "pose":
                i = ROBOTS.index(parts[1])
                poses[k, 2 * i:2 * i + 2] = msg.pose.position.x, msg.pose.position.y
            elif parts[-1] == "cmd_vel":
                i = ROBOTS.index(parts[1])
                cmds[k, 2 * i:2 * i + 2] = msg.twist.linear.x, msg.twist.linear.y
            elif parts[1] == "samples":
                samples[parts[2]].append([(p.pose.position.x, p.pose.position.y)
                                         for p in msg.poses])
    assert counts == expected_counts()
    np.testing.assert_array_equal(poses, ep.x)
    np.testing.assert_array_equal(cmds, ep.u)
    for i, r in enumerate(ROBOTS):
        np.testing.assert_array_equal(np.array(samples[r]), ep.samples_x[:, :, 2 * i:2 * i + 2])


def test_read_episode_roundtrip(written):
    path, scene, ep = written
    scene2, ep2 = read_episode(path)
    assert scene2 == scene
    assert ep2.dt == ep.dt
    for name in ("x", "u", "rho_psi", "gamma", "rho_max", "samples_x"):
        np.testing.assert_array_equal(getattr(ep2, name), getattr(ep, name), err_msg=name)
    assert ep2.metadata == ep.metadata


def test_sample_stride_and_path_decimation(tmp_path):
    rng = np.random.default_rng(5)
    scene, ep = make_scene(), make_episode(rng)
    path = write_episode(tmp_path / "s.mcap", scene, ep, sample_stride=7,
                         path_stride=4, path_max_poses=8)
    _, ep2 = read_episode(path)
    idx = sample_indices(T, 7)
    assert idx[0] == 0 and idx[-1] == T and np.all(np.diff(idx) <= 7)
    np.testing.assert_array_equal(ep2.samples_x, ep.samples_x[:, idx])
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = [(m.log_time, d) for _, c, m, d in
                reader.iter_decoded_messages(topics=["/robot2/path"])]
    ks = [round(t / (DT * 1e9)) for t, _ in msgs]
    assert ks == list(range(0, T + 1, 4)) + [T]         # every 4 steps plus the last step
    for k, (_, d) in zip(ks, msgs):
        assert len(d.poses) <= 9
        assert d.poses[-1].pose.position.x == ep.x[k, 2]   # always ends at the current pose
        assert d.poses[0].pose.position.x == ep.x[0, 2]


def test_inspect(written):
    path, scene, ep = written
    info = inspect(path)
    assert info["profile"] == "ros2"
    assert info["duration_s"] == pytest.approx(T * DT)
    assert info["start_s"] == 0.0 and info["end_s"] == pytest.approx(T * DT)
    assert info["message_count"] == sum(expected_counts().values())
    assert {t["topic"]: t["count"] for t in info["topics"]} == expected_counts()
    types = {t["topic"]: t["type"] for t in info["topics"]}
    assert types["/scene"] == "visualization_msgs/msg/MarkerArray"
    assert types["/robot1/cmd_vel"] == "geometry_msgs/msg/TwistStamped"
    assert info["episode"] == ep.metadata
    text = format_inspection(info)
    assert "/stl/phi3/funnel" in text and "transient_local" in text and "iteration" in text
    assert inspect_main(path) == text
    with pytest.raises(ValueError):
        inspect_main(path.parent / "missing.mcap")


def test_validation_errors(tmp_path):
    rng = np.random.default_rng(1)
    scene = make_scene()
    ep = make_episode(rng)
    bad = Episode(ep.dt, ep.x[:, :4], ep.u, ep.rho_psi, ep.gamma, ep.rho_max, None, {})
    with pytest.raises(ValueError, match="episode.x"):
        write_episode(tmp_path / "a.mcap", scene, bad)
    bad = Episode(ep.dt, ep.x, ep.u[:-1], ep.rho_psi, ep.gamma, ep.rho_max, None, {})
    with pytest.raises(ValueError, match="episode.u"):
        write_episode(tmp_path / "a.mcap", scene, bad)
    with pytest.raises(ValueError, match="JSON"):
        write_episode(tmp_path / "a.mcap", scene,
                      Episode(ep.dt, ep.x, ep.u, ep.rho_psi, ep.gamma, ep.rho_max, None,
                              {"f": object()}))
    with pytest.raises(ValueError, match="kind"):
        Disc((0, 0), 1.0, "wall", "")
    with pytest.raises(ValueError, match="radius"):
        Disc((0, 0), -1.0, "goal", "")
    with pytest.raises(ValueError, match="ROS name"):
        Scene(("robot 1",), (), (), (), "")
    with pytest.raises(ValueError, match="links"):
        Scene(("a", "b"), (), ((0, 2),), (), "")
    with pytest.raises(ValueError, match="dt"):
        EpisodeWriter(tmp_path / "b.mcap", scene, {})
    with EpisodeWriter(tmp_path / "c.mcap", scene, {}, dt=0.1) as w:
        with pytest.raises(ValueError, match="consecutively"):
            w.write_step(1, ep.x[1], ep.u[1], ep.rho_psi[1], ep.gamma[1], ep.rho_max)
        with pytest.raises(ValueError, match="rho_k"):
            w.write_step(0, ep.x[0], ep.u[0], ep.rho_psi[0, :2], ep.gamma[0], ep.rho_max)
        w.write_step(0, ep.x[0], ep.u[0], ep.rho_psi[0], ep.gamma[0], ep.rho_max)
    _, ep2 = read_episode(tmp_path / "c.mcap")
    np.testing.assert_array_equal(ep2.x, ep.x[:1])


def test_metadata_numpy_values_become_json(tmp_path):
    rng = np.random.default_rng(2)
    scene, ep = make_scene(), make_episode(rng, samples=False)
    meta = {"seed": np.int64(3), "cost": np.float64(0.5), "theta_norm": np.array([1.0, 2.0])}
    path = write_episode(tmp_path / "m.mcap", scene,
                         Episode(ep.dt, ep.x, ep.u, ep.rho_psi, ep.gamma, ep.rho_max, None, meta))
    _, ep2 = read_episode(path)
    assert ep2.metadata == {"seed": 3, "cost": 0.5, "theta_norm": [1.0, 2.0]}
    assert ep2.samples_x is None


def test_stamps_integer_no_drift():
    assert stamp_ns(0, 0.01) == 0
    assert stamp_ns(1000, 0.01) == 10 * 10**9
    assert stamp_ns(3, 0.1) == 300_000_000
    ks = np.arange(100_000)
    assert all(stamp_ns(int(k), 0.01) == int(k) * 10_000_000 for k in ks[::997])


# ----------------------------------------------------------------------------- interruption
CHILD = r"""
import itertools, sys, threading, time
import numpy as np
from stl_pi2_ros.recording import Disc, Scene, EpisodeWriter, install_sigterm_handler
install_sigterm_handler()
# another thread that does not block signals, as OpenBLAS's pool or a node's DDS threads: the
# kernel may hand the signal to it, which a per-thread mask would not hold back
threading.Thread(target=time.sleep, args=(3600,), daemon=True).start()
scene = Scene(("robot1", "robot2", "robot3"), (Disc((1.0, 1.0), 0.5, "goal", "g"),), ((0, 1),),
              ("a", "b", "c"), "a & b & c")
rng = np.random.default_rng(0)
with EpisodeWriter(sys.argv[1], scene, {"iteration": 0}, dt=0.1, path_stride=5) as w:
    for k in itertools.count():            # until the signal: it lands mid-step, mostly
        w.write_step(k, rng.normal(size=6), rng.normal(size=6), rng.normal(size=3),
                     rng.normal(size=3), np.ones(3))
        if k == 20:
            print("READY", flush=True)
print("NOT INTERRUPTED", flush=True)
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_writer_leaves_readable_file(tmp_path, typestore, sig):
    path = tmp_path / "interrupted.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()          # the event: 21 steps are written
        assert line.strip() == "READY", proc.stderr.read()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "NOT INTERRUPTED" not in out
    assert proc.returncode != 0
    if sig == signal.SIGTERM:
        assert proc.returncode == 143, err
    # (a) mcap + mcap_ros2: summary present, every step whole
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None
        counts: dict[str, int] = {}
        for _, ch, _, _ in reader.iter_decoded_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
    n = counts["/robot1/pose"]
    assert n >= 21
    for topic in ("/robot2/pose", "/robot3/pose", "/stl/robustness", "/stl/phi3/funnel",
                  "/robot1/cmd_vel", "/robot3/cmd_vel"):
        assert counts[topic] == n, topic     # signals deferred: only whole steps
    assert counts["/scene"] == 1 and counts["/episode/info"] == 1
    # the final path is flushed at close: last one ends at the last pose
    _, ep = read_episode(path)
    assert ep.x.shape == (n, 6) and not np.isnan(ep.x).any()
    with open(path, "rb") as f:
        last = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/robot1/path"]))[-1]
    assert len(last.decoded_message.poses) == n
    # (b) rosbags
    with AnyReader([path], default_typestore=typestore) as reader:
        n_b = sum(1 for c, _, _ in reader.messages() if c.topic == "/robot1/pose")
    assert n_b == n


def test_inspect_survives_killed_writer(tmp_path):
    """A writer killed without finishing (SIGKILL) leaves no summary; inspect still scans it."""
    rng = np.random.default_rng(11)
    scene, ep = make_scene(), make_episode(rng)
    full = tmp_path / "full.mcap"
    with EpisodeWriter(full, scene, ep.metadata, dt=DT, chunk_size=4096) as w:
        for k in range(T + 1):
            w.write_step(k, ep.x[k], ep.u[k] if k < T else None,
                         ep.rho_psi[k], ep.gamma[k], ep.rho_max)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    info = inspect(cut)
    assert info["complete"] is False and inspect(full)["complete"] is True
    counts = {t["topic"]: t["count"] for t in info["topics"]}
    assert 0 < counts["/robot1/pose"] < T + 1
    assert info["episode"] == ep.metadata
    assert "INCOMPLETE" in inspect_main(cut)


# ----------------------------------------------------------------------------- policy
def test_should_record_policy():
    assert [k for k in range(51) if should_record(k, 50)] == [0, 10, 20, 30, 40, 50]
    assert [k for k in range(26) if should_record(k, 25, 5)] == [0, 5, 10, 15, 20, 25]
    assert [k for k in range(24) if should_record(k, 23, 10)] == [0, 10, 20, 23]
    assert [k for k in range(24) if should_record(k, 23, 0)] == [0, 23]
    assert all(should_record(k, 12, 1) for k in range(13))
    assert should_record(0, 0, 10)
    for args in ((51, 50, 10), (-1, 50, 10), (3, 50, -1), (0, -1, 1), (1.0, 5, 1), (True, 5, 1)):
        with pytest.raises(ValueError):
            should_record(*args)


def test_episode_path_naming(tmp_path):
    assert episode_path(tmp_path, 0) == tmp_path / "episodes" / "iter_000.mcap"
    assert episode_path(str(tmp_path), 42) == tmp_path / "episodes" / "iter_042.mcap"
    assert episode_path(tmp_path, 1234).name == "iter_1234.mcap"
    with pytest.raises(ValueError):
        episode_path(tmp_path, -1)
    with pytest.raises(ValueError):
        episode_path(tmp_path, 1.5)


# ----------------------------------------------------------------------------- rclpy
def test_cdr_bytes_match_rclpy(written):
    pytest.importorskip("rclpy")
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import (Point, Pose, PoseStamped, Quaternion, Twist, TwistStamped,
                                   Vector3)
    from std_msgs.msg import Header
    from nav_msgs.msg import Path as PathMsg
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    path, scene, ep = written
    classes = {"/robot1/pose": PoseStamped, "/robot2/cmd_vel": TwistStamped,
               "/robot3/path": PathMsg, "/scene": MarkerArray}
    seen = set()
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=list(classes)):
            if ch.topic in seen:
                continue
            seen.add(ch.topic)
            msg = deserialize_message(m.data, classes[ch.topic])
            header = Header(stamp=Time(sec=0, nanosec=0), frame_id="world")
            if ch.topic == "/robot1/pose":       # built independently from the arrays
                yaw = math.atan2(ep.u[0, 1], ep.u[0, 0])
                msg = PoseStamped(header=header, pose=Pose(
                    position=Point(x=float(ep.x[0, 0]), y=float(ep.x[0, 1]), z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw),
                                           w=math.cos(0.5 * yaw))))
            if ch.topic == "/robot2/cmd_vel":
                msg = TwistStamped(header=header, twist=Twist(
                    linear=Vector3(x=float(ep.u[0, 2]), y=float(ep.u[0, 3]), z=0.0),
                    angular=Vector3()))
            if ch.topic == "/robot3/path":
                assert [(p.pose.position.x, p.pose.position.y)
                        for p in msg.poses] == [tuple(ep.x[0, 4:6])]
            if ch.topic == "/scene":
                assert len(msg.markers) > len(scene.discs)
            ours, theirs = bytes(m.data), bytes(serialize_message(msg))
            # Identical encapsulation kind (CDR little endian) and payload. An XTypes-1.3
            # middleware may append final padding up to a 4-byte boundary (and announce it in
            # the options' two low bits); that padding is not part of the payload.
            extra = len(theirs) - len(ours)
            assert 0 <= extra < 4 and theirs[len(ours):] == bytes(extra), ch.topic
            assert theirs[:2] == ours[:2] == b"\x00\x01", ch.topic
            assert ours[2:4] == b"\x00\x00" and theirs[3] & 0x3 in (0, extra), ch.topic
            assert theirs[4:len(ours)] == ours[4:], ch.topic
    assert seen == set(classes)


# ----------------------------------------------------------------------------- Foxglove layout
def _layout_leaves(node):
    if isinstance(node, str):
        return [node]
    return _layout_leaves(node["first"]) + _layout_leaves(node["second"])


def test_foxglove_layout_matches_recorded_topics(tmp_path):
    layout = json.loads((REPO / "config" / "foxglove_layout.json").read_text())
    assert set(layout) >= {"configById", "layout",
                           "globalVariables", "userNodes", "playbackConfig"}
    cfg = layout["configById"]
    for pid in _layout_leaves(layout["layout"]):
        assert pid in cfg, pid
        for tab in cfg[pid].get("tabs", []):
            assert all(p in cfg for p in _layout_leaves(tab["layout"]))
    assert {pid.split("!")[0] for pid in cfg} == {"3D", "Plot", "Tab", "RawMessages"}
    # a 3-robot, 7-subtask episode has every topic and field the layout uses
    rng = np.random.default_rng(3)
    scene = Scene(ROBOTS, (), ((0, 1),), tuple(f"phi{i}" for i in range(1, 8)), "task")
    ep = Episode(0.1, rng.normal(size=(4, 6)), rng.normal(size=(3, 6)), rng.normal(size=(4, 7)),
                 rng.normal(size=(4, 7)), np.ones(7), None, {})
    path = write_episode(tmp_path / "fox.mcap", scene, ep)
    recorded = {t["topic"]: t["type"] for t in inspect(path)["topics"]}
    three_d = [c for pid, c in cfg.items() if pid.startswith("3D!")]
    assert len(three_d) == 1 and three_d[0]["followTf"] == "world"
    shown = set(three_d[0]["topics"])
    assert shown == {
        "/scene", "/scene/samples"} | {f"/{r}/{s}" for r in ROBOTS for s in ("pose", "path")}
    assert shown - {"/scene/samples"} <= set(recorded)     # this episode has no samples
    plot_paths = [p["value"] for pid, c in cfg.items() if pid.startswith("Plot!")
                  for p in c["paths"]]
    funnel = {p for p in plot_paths if "/funnel." in p}
    assert funnel == {f"/stl/phi{i}/funnel.vector.{a}" for i in range(1, 8) for a in "xyz"}
    assert {p for p in plot_paths if p.startswith("/stl/robustness")} == {
        f"/stl/robustness.data[{i}]" for i in range(7)}
    for p in plot_paths:
        assert p.split(".")[0] in recorded, p
    raw = [c["topicPath"] for pid, c in cfg.items() if pid.startswith("RawMessages!")]
    assert raw == ["/episode/info"] and recorded["/episode/info"] == "std_msgs/msg/String"


# ----------------------------------------------------------------------------- issue 9
def test_rosbag2_metadata_record_names_jazzy(written):
    """The record rosbag2 Jazzy's MCAP storage writes and ``ros2 bag info`` reads."""
    path, _, _ = written
    with open(path, "rb") as f:
        records = {r.name: r.metadata for r in make_reader(f).iter_metadata()}
    from stl_pi2_ros.scenario import yaml12
    rec = records["rosbag2"]
    assert set(rec) == {"serialized_metadata", "ROS_DISTRO"} and rec["ROS_DISTRO"] == "jazzy"
    meta = yaml12.load(rec["serialized_metadata"], "rosbag2 metadata")
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["ros_distro"] == "jazzy" and meta["compression_mode"] == ""
    assert meta["duration"] == {"nanoseconds": 0} and meta["files"] == []


def test_rosbag2_reader_sees_ros_distro_jazzy(written):
    rosbag2_py = pytest.importorskip("rosbag2_py")
    path, _, _ = written
    meta = rosbag2_py.Info().read_metadata(str(path), "mcap")
    assert meta.ros_distro == "jazzy"
    assert meta.message_count > 0


def test_read_episode_without_samples_decodes_no_sample_message(written, monkeypatch):
    from stl_pi2_ros.recording import reader as reader_mod

    decoded = []
    real = reader_mod.DecoderFactory.decoder_for

    def counting(self, encoding, schema):
        inner = real(self, encoding, schema)
        name = schema.name

        def decode(data):
            decoded.append(name)
            return inner(data)
        return decode

    monkeypatch.setattr(reader_mod.DecoderFactory, "decoder_for", counting)
    path, _, ep = written
    _, got = read_episode(path, samples=False)
    assert got.samples_x is None
    assert "nav_msgs/msg/Path" not in decoded
    assert "visualization_msgs/msg/MarkerArray" not in decoded
    decoded.clear()
    _, got = read_episode(path, samples=True)
    assert decoded.count("nav_msgs/msg/Path") == N * R            # the sample paths only
    np.testing.assert_array_equal(got.x, ep.x)


def test_marker_constants_are_the_message_constants(typestore):
    from stl_pi2_ros.recording import messages

    Marker = typestore.types["visualization_msgs/msg/Marker"]
    for name in ("CYLINDER", "LINE_STRIP", "LINE_LIST", "TEXT_VIEW_FACING", "ADD"):
        assert getattr(messages, f"MARKER_{name}") == getattr(Marker, name)


def test_display_track_heading_and_path():
    from stl_pi2_ros.recording.display import DisplayTrack, decimate, due

    tr = DisplayTrack(2, path_max_poses=3)
    p = tr.add(0, [0, 0, 5, 5], [0.0, 0.0, 0.0, 1.0])       # robot 1 still, robot 2 north
    assert p[0].yaw is None and p[0].quaternion == (0.0, 0.0, 0.0, 1.0)
    assert p[1].yaw == pytest.approx(math.pi / 2)
    p = tr.add(10, [1, 0, 5, 6], [-1.0, 0.0, 0.0, 0.0])     # robot 2 stops: heading held
    assert p[0].yaw == pytest.approx(math.pi) and p[1].yaw == pytest.approx(math.pi / 2)
    p = tr.add(20, [0, 0, 5, 6], None)                      # last sample: no command
    assert p[0].yaw == pytest.approx(math.pi)
    assert [q.t_ns for q in tr.path(0)] == [0, 10, 20]
    for k in range(3, 10):
        tr.add(10 * k, [0, 0, 0, 0], None)
    assert list(decimate(10, 3)) == [0, 4, 8, 9] and len(tr.path(1)) == 4
    assert tr.path(1)[-1].t_ns == 90                        # always ends at the newest pose
    assert [k for k in range(7) if due(k, 3)] == [0, 3, 6] and due(5, 0, last=True)
    assert not any(due(k, 0) for k in range(5))
    tr.reset()
    assert tr.path(0) == [] and tr.yaw == [None, None]


def test_disc_and_scenario_share_the_radius_rule():
    from stl_pi2_ros import ConfigError

    with pytest.raises(ConfigError, match=r"Disc.radius = 0: expected a number > 0"):
        Disc((0.0, 0.0), 0, "goal", "g")
    with pytest.raises(ConfigError, match=r"Disc.radius = nan: expected a finite number"):
        Disc((0.0, 0.0), float("nan"), "goal", "g")


def test_errors_are_the_package_types(tmp_path):
    from stl_pi2_ros.errors import RecordingError

    (tmp_path / "a.mcap").write_text("not mcap")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        inspect(tmp_path / "a.mcap")
    with pytest.raises(RecordingError, match="not a readable MCAP file"):
        read_episode(tmp_path / "a.mcap")
    with pytest.raises(RecordingError, match="no such file"):
        inspect_main(tmp_path / "b.mcap")


def test_named_subtasks_give_funnel_topics(tmp_path):
    rng = np.random.default_rng(2)
    scene = Scene(ROBOTS, (), (), ("a", "b"), "a & b", subtask_names=("reach", "avoid"))
    ep = Episode(0.1, rng.normal(size=(4, 6)), rng.normal(size=(3, 6)), rng.normal(size=(4, 2)),
                 rng.normal(size=(4, 2)), np.ones(2), None, {})
    path = write_episode(tmp_path / "n.mcap", scene, ep)
    topics = {t["topic"] for t in inspect(path)["topics"]}
    assert {"/stl/reach/funnel", "/stl/avoid/funnel"} <= topics
    scene2, ep2 = read_episode(path)
    assert scene2.subtask_names == ("reach", "avoid")
    np.testing.assert_array_equal(ep2.gamma, ep.gamma)
    with pytest.raises(ValueError, match="one distinct name per subtask"):
        Scene(ROBOTS, (), (), ("a", "b"), "a & b", subtask_names=("x", "x"))

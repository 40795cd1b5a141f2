"""stl_pi2_ros.recording.cdr: the bytes equal rosbags' serialisation of the message objects
(reference_recording), message by message (property-tested) and as whole episode files.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import reference_recording as ref
from stl_pi2_ros.training import runlog
from stl_pi2_ros.errors import RecordingError
from stl_pi2_ros.recording import EpisodeWriter, cdr, read_episode, write_episode
from stl_pi2_ros.training.runner import Trainer, run

from test_recording import make_episode, make_scene

# any text without NUL: multi-byte UTF-8 and lengths 0..12 shift every later alignment
frames = st.text(st.characters(exclude_categories=("Cs",), exclude_characters="\x00"), max_size=12)
# builtin_interfaces/Time: int32 seconds (negative stamps: floor division, as Msgs.header)
stamps = st.integers(-(2**31) * 10**9, 2**31 * 10**9 - 1)
near_zero = st.integers(0, 3 * 10**9)
f64 = st.floats(allow_nan=True, allow_infinity=True)          # NaN, inf, -0.0 included
f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
uint32 = st.integers(0, 2**32 - 1)


def f64s(k):
    return arrays(np.float64, k, elements=f64)


@st.composite
def paths(draw, max_poses=24, batch=False):
    P = draw(st.integers(0, 4)) if batch else 1
    k = draw(st.integers(0, max_poses))
    return dict(
        stamp_ns=draw(stamps), frame_id=draw(frames),
        stamps_ns=np.array(draw(st.lists(st.one_of(stamps, near_zero), min_size=k, max_size=k)),
                           dtype=np.int64),
        x=draw(arrays(np.float64, (P, k), elements=f64)),
        y=draw(arrays(np.float64, (P, k), elements=f64)),
        qz=draw(arrays(np.float64, (P, k), elements=f64)),
        qw=draw(arrays(np.float64, (P, k), elements=f64)),
    )


def same(a: bytes, b: bytes) -> None:
    assert len(a) == len(b)
    assert a == b, next(i for i in range(len(a)) if a[i] != b[i])


@settings(max_examples=300, deadline=None)
@given(paths())
@example(dict(stamp_ns=0, frame_id="", stamps_ns=np.zeros(0, np.int64), x=np.zeros((1, 0)),
              y=np.zeros((1, 0)), qz=np.zeros((1, 0)), qw=np.zeros((1, 0))))
@example(dict(stamp_ns=10**9 - 1, frame_id="world", stamps_ns=np.array([1], np.int64),
              x=np.array([[-0.0]]), y=np.array([[np.nan]]), qz=np.array([[np.inf]]),
              qw=np.array([[-np.inf]])))
def test_path_equals_rosbags(p):
    a = p["stamp_ns"], p["frame_id"], p["stamps_ns"]
    xs = p["x"][0], p["y"][0], p["qz"][0], p["qw"][0]
    same(cdr.path_cdr(*a, *xs), ref.path_cdr(*a, *xs))


@settings(max_examples=100, deadline=None)
@given(paths(max_poses=9, batch=True), st.booleans())
def test_paths_batch_rows_equal_rosbags(p, identity):
    a = p["stamp_ns"], p["frame_id"], p["stamps_ns"]
    q = (0.0, 1.0) if identity else (p["qz"], p["qw"])
    rows = cdr.paths_cdr(*a, p["x"], p["y"], *q)
    assert rows.dtype == np.uint8 and rows.shape[0] == p["x"].shape[0]
    for j in range(rows.shape[0]):
        qj = q if identity else (q[0][j], q[1][j])
        same(rows[j].tobytes(), ref.path_cdr(*a, p["x"][j], p["y"][j], *qj))


def test_path_layout_by_hand():
    """One pose, frame 'ab': offsets counted by hand (after the 4-byte header)."""
    b = cdr.path_cdr(10**9 + 5, "ab", [7], [1.5], [-2.0], 0.25, 0.75)
    assert b[:4] == b"\x00\x01\x00\x00"
    body = b[4:]
    # header: sec 1, nsec 5, len 3, 'ab\0' -> 15, pad to 16, count 1 -> 20
    assert body[:16] == (1).to_bytes(4, "little") + (5).to_bytes(4, "little") + \
        (3).to_bytes(4, "little") + b"ab\0\0"
    assert body[16:20] == (1).to_bytes(4, "little")
    # pose header at 20: sec 0, nsec 7, len 3, 'ab\0' -> 35, doubles aligned to 40
    assert body[20:40] == bytes(4) + (7).to_bytes(4, "little") + (3).to_bytes(4, "little") + \
        b"ab\0" + bytes(5)
    assert np.frombuffer(body[40:], "<f8").tolist() == [1.5, -2.0, 0.0, 0.0, 0.0, 0.25, 0.75]


@settings(max_examples=200, deadline=None)
@given(stamps, frames, f64, f64, f64, f64)
def test_pose_stamped_equals_rosbags(t, frame, x, y, qz, qw):
    same(cdr.pose_stamped_cdr(t, frame, x, y, qz, qw),
         ref.pose_stamped_cdr(t, frame, x, y, qz, qw))


@settings(max_examples=200, deadline=None)
@given(stamps, frames, st.tuples(f64, f64, f64), st.tuples(f64, f64, f64))
def test_twist_stamped_equals_rosbags(t, frame, lin, ang):
    same(cdr.twist_stamped_cdr(t, frame, lin, ang), ref.twist_stamped_cdr(t, frame, lin, ang))


@settings(max_examples=200, deadline=None)
@given(stamps, frames, f64, f64, f64)
def test_vector3_stamped_equals_rosbags(t, frame, x, y, z):
    same(cdr.vector3_stamped_cdr(t, frame, x, y, z), ref.vector3_stamped_cdr(t, frame, x, y, z))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(frames, uint32, uint32), max_size=3), uint32,
       st.integers(0, 9).flatmap(f64s))
def test_float64_multiarray_equals_rosbags(dims, offset, data):
    same(cdr.float64_multiarray_cdr(dims, offset, data),
         ref.float64_multiarray_cdr(dims, offset, data))


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 4).flatmap(lambda S: st.tuples(
           st.lists(frames, min_size=S, max_size=S),
           st.lists(st.integers(-(2**31), 2**31 - 1), min_size=S, max_size=S),
           st.integers(0, 7).flatmap(lambda k: st.tuples(
               arrays(np.float64, (S, k), elements=f64),
               arrays(np.float64, (S, k), elements=f64))))),
       frames, f64, st.tuples(f32, f32, f32, f32))
def test_line_strips_equal_rosbags(spec, frame, scale_x, rgba):
    ns, ids, (x, y) = spec
    same(cdr.line_strips_cdr(frame, ns, ids, x, y, scale_x, rgba),
         ref.line_strips_cdr(frame, ns, ids, x, y, scale_x, rgba))


def test_stamps_out_of_int32_seconds_are_errors():
    big = 2**31 * 10**9
    with pytest.raises(RecordingError, match="int32"):
        cdr.pose_stamped_cdr(big, "world", 0.0, 0.0, 0.0, 1.0)
    with pytest.raises(RecordingError, match="int32"):
        cdr.path_cdr(0, "world", [0, big], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(RecordingError, match="int32"):
        cdr.path_cdr(-(2**31) * 10**9 - 1, "world", [], [], [])
    with pytest.raises(RecordingError, match="integer"):
        cdr.path_cdr(0, "world", [0.5], [0.0], [0.0])


# ----------------------------------------------------------------------------- whole files
@pytest.mark.parametrize("sample_stride, path_stride, path_max_poses",
                         [(1, 10, 250), (3, 1, 2), (7, 3, 7), (50, 4, 12)])
def test_episode_file_bytes_equal_reference_writer(tmp_path, sample_stride, path_stride,
                                                   path_max_poses):
    scene, ep = make_scene(), make_episode(np.random.default_rng(sample_stride))
    kw = dict(sample_stride=sample_stride, path_stride=path_stride, path_max_poses=path_max_poses)
    a = write_episode(tmp_path / "new.mcap", scene, ep, **kw)
    b = ref.write_episode_reference(tmp_path / "ref.mcap", scene, ep, **kw)
    assert a.read_bytes() == b.read_bytes()


def test_interrupted_writer_bytes_equal_reference(tmp_path):
    """Steps written one by one and a close before the last step: the same file."""
    scene, ep = make_scene(), make_episode(np.random.default_rng(5))
    files = []
    for cls, name in ((EpisodeWriter, "new.mcap"), (ref.ReferenceEpisodeWriter, "ref.mcap")):
        with cls(tmp_path / name, scene, ep.metadata, dt=ep.dt, path_stride=7,
                 path_max_poses=5) as w:
            for k in range(23):
                w.write_step(k, ep.x[k], ep.u[k], ep.rho_psi[k], ep.gamma[k], ep.rho_max)
            w.write_samples(ep.samples_x[:, :30], stride=4)
        files.append(w.path.read_bytes())
    assert files[0] == files[1]


def test_training_episodes_equal_reference_writer(consensus, tmp_path, monkeypatch):
    """The episodes a consensus training records (samples included), through both writers."""
    pairs = []

    def both(path, scene, ep, **kw):
        out = write_episode(path, scene, ep, **kw)
        pairs.append((out, ref.write_episode_reference(out.with_suffix(".ref"), scene, ep, **kw)))
        return out

    monkeypatch.setattr(runlog, "write_episode", both)
    tr = Trainer(consensus, seed=0, iterations=2, samples=12)
    recorder = runlog.RunRecorder(tmp_path / "run", tr)
    run(tr, recorder.on_entry)
    recorder.close()                              # the episodes are written in the background
    assert len(pairs) >= 2
    with_samples = 0
    for a, b in pairs:
        a = a.with_name(a.name.removesuffix(".part"))    # renamed once whole (runlog)
        assert a.read_bytes() == b.read_bytes(), a.name
        (_, ea), (_, eb) = read_episode(a), read_episode(b)
        for name in ("x", "u", "rho_psi", "gamma", "rho_max"):
            np.testing.assert_array_equal(getattr(ea, name), getattr(eb, name))
        if ea.samples_x is not None:
            with_samples += 1
            assert ea.samples_x.shape == (12, 101, consensus.n)
            np.testing.assert_array_equal(ea.samples_x, eb.samples_x)
    assert with_samples >= 1

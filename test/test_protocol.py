"""The node graph's messages without ROS: named headers, their encoding and their checks."""

import math
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros import load_scenario
from stl_pi2_ros.graph.protocol import (HEADERS, BatchSpec, BlockReport, Command, Feedforward,
                                        ProtocolError, RobotUpdate, State, Trajectory,
                                        block_payload, check_seed, check_spec, check_update,
                                        decode, dims_of, encode, fingerprint_refusal,
                                        scenario_fingerprint, split_block, split_trajectory,
                                        trajectory_payload)

EXAMPLES = [
    (BatchSpec(run=99, batch=3, attempt=1, first_row=51, size=50, n_samples=100,
               seed=2 ** 40 + 1, fingerprint=2 ** 32 - 1), None),
    (Feedforward(run=2 ** 31 - 1, batch=4, robot=2, first_row=0, law_code=1, gain=0.5,
                 fingerprint=12345), np.arange(24.0).reshape(3, 4, 2)),
    (RobotUpdate(run=5, batch=2, attempt=0, first_row=3, size=4, batch_size=7, draws=6,
                 updates=1, restart=True, lam=141.4, law_code=1, gain=1.0, seed=7,
                 fingerprint=99), np.full(6, 1 / 6)),
    (State(run=5, batch=2, epoch=3, step=999, sim_time=12.34), np.ones((3, 6))),
    (Command(run=5, batch=2, epoch=3, step=999, robot=1), np.ones((3, 2))),
    (Trajectory(run=5, batch=2, attempt=1, first_row=51, steps=4), np.ones((2, 9, 6))),
    (BlockReport(run=5, batch=2, updates=1, robot=0), np.ones((4, 6))),
]


# ----- encode / decode -----------------------------------------------------------------------
@pytest.mark.parametrize("header, payload", EXAMPLES)
def test_every_header_round_trips(header, payload):
    dims, flat, offset = encode(header, payload)
    cls = type(header)
    assert offset == 1 + len(fields(cls)) == cls.offset()
    assert flat[0] == cls.KIND
    assert [d[0] for d in dims] == list(cls.LABELS)
    got, view = decode(cls, flat, offset, dims)
    assert got == header
    for f in fields(cls):                                   # the right Python types back
        assert type(getattr(got, f.name)).__name__ == f.type
    want = np.zeros(0) if payload is None else payload
    assert view.shape == want.shape and np.array_equal(view, want)
    assert np.shares_memory(view, flat) or view.size == 0   # a view, no copy


def test_header_values_are_in_the_documented_order():
    dims, flat, offset = encode(State(run=5, batch=2, epoch=3, step=7, sim_time=0.07),
                                np.arange(6.0).reshape(1, 6))
    assert list(flat[:offset]) == [4, 5, 2, 3, 7, 0.07] and offset == 6
    assert dims == (("rollout", 1, 6), ("state", 6, 6))
    assert list(flat[offset:]) == list(range(6))


def test_kinds_are_distinct():
    assert len({cls.KIND for cls in HEADERS}) == len(HEADERS)


@given(run=st.integers(0, 2 ** 31 - 1), batch=st.integers(0, 2 ** 31 - 1),
       epoch=st.integers(0, 2 ** 40), step=st.integers(0, 10 ** 6),
       robot=st.integers(0, 100))
@settings(max_examples=50, deadline=None)
def test_command_round_trips_exactly(run, batch, epoch, step, robot):
    h = Command(run=run, batch=batch, epoch=epoch, step=step, robot=robot)
    dims, flat, offset = encode(h, np.zeros((2, 2)))
    assert decode(Command, flat, offset, dims)[0] == h


def _state():
    dims, flat, offset = encode(State(run=5, batch=2, epoch=3, step=7, sim_time=0.07),
                                np.zeros((2, 6)))
    return flat, offset, dims


def test_a_message_of_another_kind_is_rejected():
    dims, flat, offset = encode(Command(5, 2, 3, 7, 1), np.zeros((2, 2)))
    with pytest.raises(ProtocolError, match="a Command message, expected a State message"):
        decode(State, flat, offset, dims)
    with pytest.raises(ProtocolError, match="kind 42.0"):
        decode(State, np.array([42.0, 1, 2]), 6, dims)
    with pytest.raises(ProtocolError, match="an empty message"):
        decode(State, np.zeros(0), 6, dims)


@pytest.mark.parametrize("mutate, why", [
    (lambda f, o, d: (f, o - 1, d), "data_offset = 5, expected 6"),
    (lambda f, o, d: (f[:-1], o, d), "values"),
    (lambda f, o, d: (f, o, (("x", 2, 12), d[1])), "labels"),
    (lambda f, o, d: (np.concatenate([f[:1], [1.5], f[2:]]), o, d), "run = 1.5"),
    (lambda f, o, d: (np.concatenate([f[:2], [math.nan], f[3:]]), o, d), "batch"),
    (lambda f, o, d: (np.concatenate([f[:3], [math.inf], f[4:]]), o, d), "epoch"),
])
def test_malformed_messages_are_rejected(mutate, why):
    with pytest.raises(ProtocolError, match=why):
        decode(State, *mutate(*_state()))


def test_a_bool_field_must_be_zero_or_one():
    header, payload = EXAMPLES[2]
    dims, flat, offset = encode(header, payload)
    flat[9] = 2.0                                           # restart
    with pytest.raises(ProtocolError, match="restart"):
        decode(RobotUpdate, flat, offset, dims)


def test_encode_needs_one_label_per_axis():
    with pytest.raises(ProtocolError, match="labels"):
        encode(Command(1, 1, 1, 0, 0), np.zeros((2, 3, 1)))
    assert dims_of((3, 4, 2), ("a", "b", "c")) == (("a", 3, 24), ("b", 4, 8), ("c", 2, 2))


# ----- checks --------------------------------------------------------------------------------
def test_spec_and_update_checks():
    spec = EXAMPLES[0][0]
    assert check_spec(spec) is spec and spec.key == (99, 3, 1)
    from dataclasses import replace
    for bad in (dict(size=0), dict(first_row=-1), dict(n_samples=-1), dict(attempt=-1)):
        with pytest.raises(ProtocolError, match="batch spec"):
            check_spec(replace(spec, **bad))
    with pytest.raises(ProtocolError, match="2\\^53"):
        check_seed(2 ** 53)
    assert check_seed(2 ** 53 - 1) == 2 ** 53 - 1
    up, w = EXAMPLES[2]
    assert check_update(up, w) is up
    for bad in (dict(draws=8), dict(size=5), dict(first_row=-1), dict(batch_size=0)):
        with pytest.raises(ProtocolError, match="rows"):
            check_update(replace(up, **bad), w)
    with pytest.raises(ProtocolError, match="finite"):
        check_update(up, np.array([0.5, math.nan]))


def test_trajectory_and_block_payloads_round_trip():
    rng = np.random.default_rng(0)
    x, u = rng.standard_normal((4, 6, 2)), rng.standard_normal((4, 5, 2))
    payload = trajectory_payload(x, u)
    assert payload.shape == (4, 11, 2)
    x2, u2 = split_trajectory(payload, 5)
    assert np.array_equal(x2, x) and np.array_equal(u2, u)
    assert x2.flags.c_contiguous and u2.flags.c_contiguous
    with pytest.raises(ProtocolError):
        split_trajectory(payload, 4)
    theta, cov = rng.standard_normal((5, 2)), rng.standard_normal((5, 2, 2))
    t2, c2 = split_block(block_payload(theta, cov), 5)
    assert np.array_equal(t2, theta) and np.array_equal(c2, cov)
    with pytest.raises(ProtocolError, match="block"):
        split_block(np.zeros((4, 6)), 5)


def test_fingerprint_identifies_the_scenario(config_dir):
    a = scenario_fingerprint(load_scenario(config_dir / "navigation.yaml"))
    assert a == scenario_fingerprint(load_scenario(config_dir / "navigation.yaml"))
    assert 0 <= a < 2 ** 32
    others = {scenario_fingerprint(load_scenario(config_dir / f)) for f in
              ("navigation_noisy.yaml", "consensus.yaml")}
    assert a not in others and len(others) == 2


def test_fingerprint_covers_the_pi2_settings(config_dir, tmp_path):
    text = (config_dir / "navigation.yaml").read_text()
    assert "cov_init" in text
    other = tmp_path / "navigation.yaml"
    other.write_text(text.replace("cov_init: 2.0e-3", "cov_init: 3.0e-3"))
    assert other.read_text() != text
    assert (scenario_fingerprint(load_scenario(other))
            != scenario_fingerprint(load_scenario(config_dir / "navigation.yaml")))


def test_a_refusal_names_both_files():
    msg = fingerprint_refusal("feedforward of run 5", 1, 2, "/a/mine.yaml", "/b/theirs.yaml")
    assert "/a/mine.yaml" in msg and "/b/theirs.yaml" in msg and "1" in msg and "2" in msg
    assert "unknown" in fingerprint_refusal("x", 1, 2, "/a/mine.yaml", None)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_a_non_finite_header_is_malformed_in_every_field(bad):
    """Every header field of every kind: NaN or inf is refused by ``decode`` (an int field as
    not an integer, a float field as not finite), never read as a value.
    """
    from dataclasses import fields

    from stl_pi2_ros.graph.protocol import HEADERS, decode, encode

    for cls in HEADERS:
        good = cls(**{f.name: (1.0 if f.type == "float" else 1) for f in fields(cls)})
        dims, flat, off = encode(good, np.zeros((1,) * len(cls.LABELS)))
        decode(cls, flat, off, dims)
        for i in range(1, off):
            broken = flat.copy()
            broken[i] = bad
            with pytest.raises(ProtocolError, match="not an integer|not finite"):
                decode(cls, broken, off, dims)

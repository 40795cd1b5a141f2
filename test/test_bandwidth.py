"""The traffic figures of stl_pi2_ros.bandwidth against CDR sizes computed by hand."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros import bandwidth as bw
from stl_pi2_ros import protocol


def _align(pos, k):
    return (pos + k - 1) // k * k


def cdr_multiarray(labels, values):
    """CDR size of a Float64MultiArray, by the XCDR1 rules (an independent reference).

    Encapsulation header (4 bytes, not counted for alignment); then the dim sequence (uint32
    count; per dim: uint32 length + label + NUL, uint32 size, uint32 stride), uint32
    data_offset, uint32 count of data, float64s aligned to 8.
    """
    pos = 4                                            # the dim sequence length
    for lab in labels:
        pos = _align(pos, 4) + 4 + len(lab) + 1        # string
        pos = _align(pos, 4) + 8                       # size, stride
    pos = _align(pos, 4) + 4 + 4                       # data_offset, data length
    pos = _align(pos, 8) + 8 * values
    return 4 + pos


def test_the_state_message_at_the_papers_sizes_by_hand():
    # B = 101 rollouts, n = 6: dims "rollout" (4+8, then size, stride) ends at 24, "state"
    # (4+6 -> 34, pad 36, +8) at 44, data_offset 48, length 52, pad 56, (5 + 606) * 8 = 4888
    assert bw.multiarray_bytes(*bw.state_message(101, 6)) == 4 + 56 + 8 * (5 + 606) == 4948
    assert bw.multiarray_bytes(*bw.command_message(101)) == 4 + 56 + 8 * (5 + 202) == 1716


def test_one_step_and_one_batch_of_the_central_mode_by_hand():
    # per step: the state to each of the 3 controllers, each command back
    fl = bw.flows("central", N=100, T=1000, R=3)
    assert bw.step_bytes(fl) == 3 * 4948 + 3 * 1716 == 19992
    # per batch: 1000 steps, 102 clocks to 4 nodes, the spec, the trajectory (101, 2001, 6)
    # and 3 feedforwards (101, 1000, 2) of 3 labels ("rollout", "step", "input")
    trajectory = cdr_multiarray(("rollout", "x_then_u", "state"), 5 + 101 * 2001 * 6)
    feedforward = cdr_multiarray(("rollout", "step", "input"), 5 + 101 * 1000 * 2)
    assert feedforward == 1616116
    expected = 1000 * 19992 + 4 * 102 * 12 + cdr_multiarray(("spec",), 7) + trajectory \
        + 3 * feedforward
    assert bw.batch_bytes(fl) == expected


def test_the_robots_mode_replaces_the_feedforward_by_the_weights():
    N, T, R = 20, 50, 2
    central, robots = bw.flows("central", N, T, R), bw.flows("robots", N, T, R)
    ff = cdr_multiarray(("rollout", "step", "input"), 5 + (N + 1) * T * 2)
    w = cdr_multiarray(("sample",), 5 + N)
    assert bw.batch_bytes(central) - bw.batch_bytes(robots) == R * (ff - w)
    assert bw.step_bytes(central) == bw.step_bytes(robots)
    gather = [f for f in robots if f.per == "run"]
    assert [f.bytes for f in gather] == [R * cdr_multiarray(("step", "input"), 5 + 2 * T)]


@settings(max_examples=40, deadline=None)
@given(shape=st.lists(st.integers(0, 7), min_size=1, max_size=3),
       labels=st.lists(st.text("abcxyz_", min_size=0, max_size=9), min_size=3, max_size=3))
def test_serialised_size_equals_the_hand_rule(shape, labels):
    labels = labels[:len(shape)]
    dims, flat = protocol.pack(1, 2, 3, np.zeros(shape), labels)
    assert bw.multiarray_bytes(dims, flat) == cdr_multiarray(labels, flat.size)


def test_the_wire_estimate_by_hand():
    # 100 bytes: one DATA (24 + 100) in one RTPS message (48) in one UDP datagram (8), one
    # IP packet (20) in one Ethernet frame (38)
    assert bw.on_the_wire(100) == 100 + 24 + 48 + 8 + 20 + 38
    # 2 fragments of 1344 + 1 byte, one RTPS message: 48 + 36 + 1344 + 36 + 1 = 1465 bytes,
    # + UDP 8 = 1473 <= 1480: one IP packet
    assert bw.on_the_wire(1345) == 1465 + 8 + 20 + 38
    big = bw.on_the_wire(10 ** 7)
    assert 1.05 < big / 10 ** 7 < 1.08            # a few percent of headers for large messages


def test_a_bad_mode_is_refused():
    with pytest.raises(ValueError, match="mode = 'shards'"):
        bw.flows("shards", 10, 10, 1)


def test_the_report_names_both_modes():
    text = bw.report(N=8, T=20, R=1, K=2)
    assert "| central |" in text and "| robots |" in text and "Mbit/s" in text


def test_a_training_ends_with_the_mean_policy_alone():
    batches = bw.training_flows("central", N=8, T=20, R=2, K=3)
    assert len(batches) == 4
    state = [f.size for f in batches[-1] if f.topic == "/sim/state"]
    assert state == [cdr_multiarray(("rollout", "state"), 5 + 1 * 4)]      # B = 1, n = 4
    # the simulator sends 2 states a step and the trajectory per batch; nothing else is its own
    sim = bw.sent_by(batches, "simulator", framing=14)
    assert sim == sum(f.copies * f.count * bw.on_the_wire(f.size, 14)
                      for fl in batches for f in fl
                      if f.topic in ("/sim/state", "/clock", "/sim/trajectory"))

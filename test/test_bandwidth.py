"""The traffic figures of stl_pi2_ros.graph.bandwidth against CDR sizes computed by hand."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.graph import bandwidth as bw
from stl_pi2_ros.graph import protocol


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
    # (4+6 -> 34, pad 36, +8) at 44, data_offset 48, length 52, pad 56; the header is kind
    # plus run, batch, epoch, step, sim_time (6 values), then 606 states: (6 + 606) * 8 = 4896
    assert bw.multiarray_bytes(*bw.state_message(101, 6)) == 4 + 56 + 8 * (6 + 606) == 4956
    # kind, run, batch, epoch, step, robot, then 202 commands
    assert bw.multiarray_bytes(*bw.command_message(101)) == 4 + 56 + 8 * (6 + 202) == 1724


def test_one_step_and_one_batch_of_the_central_mode_by_hand():
    # per step: the state to each of the 3 controllers, each command back
    fl = bw.flows("central", N=100, T=1000, R=3)
    assert bw.step_bytes(fl) == 3 * 4956 + 3 * 1724 == 20040
    # per batch: 1000 steps, 102 clocks to 4 nodes, the spec, the trajectory (101, 2001, 6)
    # and 3 feedforwards (101, 1000, 2) of 3 labels ("rollout", "step", "input")
    # headers: trajectory kind + 5 fields, feedforward kind + 7, spec kind + 9 (no payload)
    trajectory = cdr_multiarray(("rollout", "x_then_u", "state"), 6 + 101 * 2001 * 6)
    feedforward = cdr_multiarray(("rollout", "step", "input"), 8 + 101 * 1000 * 2)
    assert feedforward == 1616140
    expected = 1000 * 20040 + 4 * 102 * 12 + cdr_multiarray(("none",), 10) + trajectory \
        + 3 * feedforward
    assert bw.batch_bytes(fl) == expected


def test_the_robots_mode_replaces_the_feedforward_by_the_weights():
    N, T, R = 20, 50, 2
    central, robots = bw.flows("central", N, T, R), bw.flows("robots", N, T, R)
    ff = cdr_multiarray(("rollout", "step", "input"), 8 + (N + 1) * T * 2)
    w = cdr_multiarray(("sample",), 15 + N)                    # kind + 14 fields, N weights
    block = cdr_multiarray(("step", "theta_then_cov"), 5 + 6 * T)   # theta (T, 2), cov (T, 4)
    assert bw.batch_bytes(central) - bw.batch_bytes(robots) == R * (ff - w - block)
    assert bw.step_bytes(central) == bw.step_bytes(robots)


@settings(max_examples=40, deadline=None)
@given(shape=st.lists(st.integers(0, 7), min_size=1, max_size=3),
       )
def test_serialised_size_equals_the_hand_rule(shape):
    header = {1: protocol.RobotUpdate(1, 2, 0, 0, 1, 1, 0, 0, False, 1.0, 1, 1.0, 0, 0),
              2: protocol.State(1, 2, 3, 4, 0.5),
              3: protocol.Trajectory(1, 2, 0, 0, 3)}[len(shape)]
    dims, flat, _ = protocol.encode(header, np.zeros(shape))
    assert bw.multiarray_bytes(dims, flat) == cdr_multiarray(type(header).LABELS, flat.size)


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
    state = [f.size for f in batches[-1] if f.topic == "/simulator/state"]
    assert state == [cdr_multiarray(("rollout", "state"), 6 + 1 * 4)]      # B = 1, n = 4
    # the simulator sends 2 states a step and the trajectory per batch; nothing else is its own
    sim = bw.sent_by(batches, "simulator", framing=14)
    assert sim == sum(f.copies * f.count * bw.on_the_wire(f.size, 14)
                      for fl in batches for f in fl
                      if f.topic in ("/simulator/state", "/clock", "/simulator/trajectory"))

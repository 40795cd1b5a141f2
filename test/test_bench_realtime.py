"""bench_deploy_realtime without ROS: the summaries it prints, the busy loops of --busy."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_deploy_realtime as bench  # noqa: E402


def test_latency_summary_leaves_out_each_robots_last_command():
    # robot a: 1, 2 (3 is its stop); robot b: 10 (20 its stop) -> 1, 2, 10
    out = bench.latency_summary({"a": [1.0, 2.0, 3.0], "b": [10.0, 20.0]})
    assert out["median"] == 2.0
    assert out["max"] == 10.0
    assert out["p95"] == pytest.approx(2.0 + 0.9 * 8.0)


def test_latency_summary_without_any_command_is_none():
    # a run beside a stray launch in the same domain received no cmd_vel at all: the verdict
    # must still be reported (it crashed with "need at least one array to concatenate")
    assert bench.latency_summary({"a": [], "b": [4.0]}) is None
    assert bench.latency_summary({}) is None


def test_spread_keeps_every_value_and_is_none_for_none():
    # the plans' arrivals: every plan counts (no stop to leave out)
    assert bench.spread([101.0, 99.0, 130.0]) == {"median": 101.0, "p95": pytest.approx(127.1),
                                                  "max": 130.0}
    assert bench.spread([]) is None


def test_busy_loops_spin_for_the_block_and_are_gone_after():
    with bench.busy_loops(2) as procs:
        assert len(procs) == 2 and all(p.poll() is None for p in procs)
    assert all(p.poll() is not None for p in procs)
    with bench.busy_loops(0) as procs:
        assert procs == []

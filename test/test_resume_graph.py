"""The learner's ``resume:=true``: a learner SIGKILLed mid-run and started again with
``resume:=true`` finishes the run with the bits of one process (the resume code is the
CLI's: ``runlog.RunRecorder(resume=True)``). Every node in its own process; slow (about a
minute on 2 cores): ``python -m pytest -m slow test/test_resume_graph.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

import stl_pi2_ros  # noqa: E402
from stl_pi2_ros.recording import read_episode  # noqa: E402

pytestmark = pytest.mark.slow


def _env():
    from ros_domain import domain_id

    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id())
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _node(module, *ros_args):
    return [sys.executable, "-m", f"stl_pi2_ros.nodes.{module}", "--ros-args", *ros_args]


def without(entry: dict, *keys) -> dict:
    return {k: v for k, v in entry.items() if k not in keys}


@pytest.mark.parametrize("learning", ["central", "robots"])
def test_a_killed_learner_resumes_with_the_same_bits(config_dir, tmp_path, learning):
    scenario = str(config_dir / "consensus.yaml")
    K, N = 5, 8
    run = tmp_path / "run"
    env = _env()
    sc = ["-p", f"scenario:={scenario}"]
    learner_args = [*sc, "-p", f"iterations:={K}", "-p", f"samples:={N}", "-p",
                    f"out_dir:={run}", "-p", "record_every:=1", "-p", "startup_timeout:=60.0",
                    "-p", f"learning:={learning}", "-p", "max_retries:=4"]
    procs = [subprocess.Popen(_node("simulator", *sc), env=env, stderr=subprocess.DEVNULL)]
    for r in ("robot1", "robot2", "robot3"):
        procs.append(subprocess.Popen(_node("controller", "-r", f"__ns:=/{r}", *sc), env=env,
                                      stderr=subprocess.DEVNULL))
    learner = subprocess.Popen(_node("learner", *learner_args), env=env,
                               stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            try:
                if len(json.loads((run / "summary.json").read_text())["history"]) >= 2:
                    break
            except (OSError, ValueError, KeyError):
                pass
            assert learner.poll() is None, learner.stderr.read()[-3000:]
            time.sleep(0.05)
        else:
            raise AssertionError("no training progress within 180 s")
        learner.send_signal(signal.SIGKILL)                   # mid-run, mid-batch
        learner.wait(timeout=30)
        with np.load(run / "checkpoint.npz") as z:
            landed = json.loads(str(z["meta"]))["state"]["next_index"]
        assert 2 <= landed <= K

        # another run's settings are refused on one line
        other = subprocess.run(_node("learner", *learner_args, "-p", "resume:=true", "-p",
                                     "samples:=9"), env=env, capture_output=True, text=True,
                               timeout=120)
        assert other.returncode == 2, other.stderr[-2000:]
        assert "setting samples = 8 there, 9 here" in other.stderr

        again = subprocess.run(_node("learner", *learner_args, "-p", "resume:=true"),
                               env=env, capture_output=True, text=True, timeout=300)
        assert again.returncode == 0, again.stderr[-3000:]
    finally:
        for p in [*procs, learner]:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in [*procs, learner]:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    reference = stl_pi2_ros.train(
        stl_pi2_ros.load_scenario(scenario), seed=0, iterations=K, samples=N,
        **({"cov_structure": "per_robot"} if learning == "robots" else {}))
    got = np.load(run / "theta.npz")
    np.testing.assert_array_equal(got["theta_next"], reference.theta)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "finished"
    if learning == "robots":               # the controllers, still up, met a new run id
        assert "giving it back" in again.stderr, again.stderr[-3000:]
    assert ([without(e, "wall_s") for e in summary["history"]]
            == [without(e, "wall_s") for e in reference.history])
    assert summary["episodes"] == [f"iter_{k:03d}.mcap" for k in range(K + 1)]
    for name in summary["episodes"]:
        read_episode(run / "episodes" / name)
    assert not list((run / "episodes").glob("*.part"))

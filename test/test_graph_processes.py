"""The node graph as separate processes (as ``ros2 launch`` runs it): a controller killed
mid-batch stops the learner with exit code 1, status ``failed``, the robot named, and every
MCAP file readable; in both learning modes. Slow (about half a minute each): ``-m slow``.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from stl_pi2_ros.recording import read_episode  # noqa: E402

pytestmark = pytest.mark.slow


def _env():
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = os.environ.get("STL_PI2_TEST_DOMAIN", str(70 + os.getpid() % 10))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _node(module, *ros_args):
    return [sys.executable, "-m", f"stl_pi2_ros.nodes.{module}", "--ros-args", *ros_args]


@pytest.mark.parametrize("learning", ["central", "robots"])
def test_a_killed_controller_stops_the_learner_with_exit_code_1(config_dir, tmp_path,
                                                                learning):
    scenario = str(config_dir / "consensus.yaml")
    run = tmp_path / "run"
    env = _env()
    sc = ["-p", f"scenario:={scenario}"]
    procs = {"simulator": subprocess.Popen(_node("simulator", *sc, "-p", "step_timeout:=1.0"),
                                           env=env, stderr=subprocess.DEVNULL)}
    for r in ("robot1", "robot2", "robot3"):
        procs[r] = subprocess.Popen(_node("controller", "-r", f"__ns:=/{r}", *sc), env=env,
                                    stderr=subprocess.DEVNULL)
    learner = subprocess.Popen(
        _node("learner", *sc, "-p", "iterations:=20", "-p", "samples:=8", "-p",
              f"out_dir:={run}", "-p", f"learning:={learning}", "-p", "max_retries:=1",
              "-p", "startup_timeout:=60.0", "-p", "record_every:=1"),
        env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if len(json.loads((run / "summary.json").read_text())["history"]) >= 2:
                    break
            except (OSError, ValueError, KeyError):
                pass
            assert learner.poll() is None, learner.stderr.read()
            time.sleep(0.05)
        else:
            raise AssertionError("no training progress within 120 s")
        procs["robot3"].send_signal(signal.SIGKILL)            # mid-batch
        rc = learner.wait(timeout=120)
        err = learner.stderr.read()
    finally:
        for p in [*procs.values(), learner]:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in [*procs.values(), learner]:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    assert rc == 1, err[-2000:]
    assert "robot3" in err and "giving up" in err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["learning"] == learning
    assert summary["episodes"]
    for name in summary["episodes"]:
        read_episode(run / "episodes" / name)          # finished and readable

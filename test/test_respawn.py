"""Crash recovery: ``ros2 launch stl_pi2_ros consensus.launch.py respawn:=true`` restarts a
simulator or a controller that dies, and the training ends with the bits of one process.

In each learning mode a controller (robot2) is SIGKILLed mid-run, then the simulator; launch
respawns each, the node rejoins at the next try of the batch (with ``learning:=robots`` the
controller first gets its block back from the learner: ``lost_state`` -> ``restore``). Needs
``ros2 launch`` and the built, sourced package; slow (a few minutes):
``python -m pytest -m slow test/test_respawn.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

import stl_pi2_ros  # noqa: E402
from stl_pi2_ros.recording import read_episode  # noqa: E402

pytestmark = pytest.mark.slow


def _requirements() -> str | None:
    if shutil.which("ros2") is None:
        return "needs ros2 on PATH"
    if subprocess.run(["ros2", "pkg", "prefix", "stl_pi2_ros"], capture_output=True).returncode:
        return "needs the ROS package stl_pi2_ros (build and source the workspace)"
    return None


def children(pid: int) -> list[int]:
    """Every descendant process of ``pid`` (from /proc)."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for c in kids.get(p, []):
            out.append(c)
            todo.append(c)
    return out


def node_pid(launch_pid: int, executable: str, namespace: str = "") -> int | None:
    """The process of a node the launch started (by its command line)."""
    for p in children(launch_pid):
        try:
            cmd = (Path("/proc") / str(p) / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [c.decode(errors="replace") for c in cmd]
        if not any(w.endswith(f"/{executable}") or w == executable for w in words):
            continue
        if namespace and f"__ns:={namespace}" not in words:
            continue
        if not namespace and any(w.startswith("__ns:=") for w in words):
            continue
        return p
    return None


def history_len(run: Path) -> int:
    try:
        return len(json.loads((run / "summary.json").read_text())["history"])
    except (OSError, ValueError, KeyError):
        return 0


def without(entry: dict, *keys) -> dict:
    return {k: v for k, v in entry.items() if k not in keys}


@pytest.mark.parametrize("learning", ["central", "robots"])
def test_a_killed_controller_and_simulator_are_respawned_and_the_bits_stay(
        config_dir, tmp_path, learning):
    reason = _requirements()
    if reason:
        pytest.skip(reason)
    from ros_domain import domain_id

    K, N = 5, 8
    run = tmp_path / "run"
    params = tmp_path / "params.yaml"
    # a dead simulator is noticed after batch_timeout: short here, a batch takes seconds
    params.write_text((config_dir / "consensus_params.yaml").read_text()
                      .replace("batch_timeout: 120.0", "batch_timeout: 40.0"))
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id()), PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    launch = subprocess.Popen(
        ["ros2", "launch", "stl_pi2_ros", "consensus.launch.py", "respawn:=true",
         f"learning:={learning}", f"iterations:={K}", f"samples:={N}", f"out_dir:={run}",
         "record_every:=1", f"params_file:={params}"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    killed = []
    try:
        for at, exe, ns in ((2, "controller", "/robot2"), (4, "simulator", "")):
            deadline = time.monotonic() + 300
            while history_len(run) < at:
                assert launch.poll() is None, launch.stdout.read()[-4000:]
                assert time.monotonic() < deadline, f"no entry {at} within 300 s"
                time.sleep(0.05)
            pid = node_pid(launch.pid, exe, ns)
            assert pid is not None, f"no {exe} {ns} process"
            os.kill(pid, signal.SIGKILL)
            killed.append((exe, ns, at))
        out, _ = launch.communicate(timeout=600)
    finally:
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)
            try:
                launch.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(launch.pid, signal.SIGKILL)
    assert out.count("respawn") or "process has died" in out, out[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "finished", out[-5000:]
    if learning == "robots":
        assert "lost its exploration block" in out and "block restored" in out, out[-5000:]
    reference = stl_pi2_ros.train(
        stl_pi2_ros.load_scenario(config_dir / "consensus.yaml"), seed=0, iterations=K,
        samples=N, **({"cov_structure": "per_robot"} if learning == "robots" else {}))
    got = np.load(run / "theta.npz")
    np.testing.assert_array_equal(got["theta_next"], reference.theta)
    assert ([without(e, "wall_s") for e in summary["history"]]
            == [without(e, "wall_s") for e in reference.history])
    for name in summary["episodes"]:
        read_episode(run / "episodes" / name)
    print(f"{learning}: killed {killed}; finished")

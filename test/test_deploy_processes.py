"""The deployment with every node in its own process, as users run it, with the CPU loaded.

Each node runs as ``python -m stl_pi2_ros.nodes.<node>`` with the parameters and remaps of
``deploy.launch.py``, beside a busy process (``while 1: pass``) that takes a core. In lockstep
the monitor's verdict must be exact: no sample held, and robustness and cost equal to
``stl-pi2 evaluate``'s (to 1e-9). Slow (a few processes start and compile their kernels).
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from std_msgs.msg import String  # noqa: E402

from stl_pi2_ros import cli  # noqa: E402
from stl_pi2_ros.deploy.run import load_run  # noqa: E402
from stl_pi2_ros.nodes.deploy_common import (START_QOS, TOPIC_VERDICT,  # noqa: E402
                                             controller_remaps, monitor_remaps)

from ros_domain import domain_id  # noqa: E402

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


def node_cmd(node, params, *, name, namespace="/", remaps=()):
    args = [sys.executable, "-m", f"stl_pi2_ros.nodes.{node}", "--ros-args",
            "-r", f"__node:={name}", "-r", f"__ns:={namespace}"]
    for src, dst in remaps:
        args += ["-r", f"{src}:={dst}"]
    for k, v in params.items():
        text = json.dumps(v) if isinstance(v, bool) else str(v)
        args += ["-p", f"{k}:={text}"]
    return args


def deploy_processes(run_dir, *, mode="holonomic", lockstep=True, look_ahead=0.1):
    """The commands deploy.launch.py runs for ``run_dir`` (plant:=true, noise:=false)."""
    robots = load_run(run_dir).scenario.robots
    unicycle = mode == "unicycle"
    common = {"run_dir": str(run_dir), "use_sim_time": lockstep, "sync": lockstep}
    cmds = [node_cmd("monitor", {**common, "look_ahead": look_ahead if unicycle else 0.0},
                     name="monitor", remaps=monitor_remaps())]
    for r in robots:
        cmds.append(node_cmd("deploy_controller", {
            **common, "robot": r, "cmd_mode": mode, "add_drift": unicycle,
            "look_ahead": look_ahead, "autostart": True}, name="deploy_controller",
            namespace=f"/{r}", remaps=controller_remaps(r)))
    cmds.append(node_cmd("plant", {
        "run_dir": str(run_dir), "robot_model": mode, "add_drift": not unicycle,
        "noise": False, "lockstep": lockstep, "look_ahead": look_ahead if unicycle else 0.0},
        name="plant"))
    return cmds


def run_deployment(run_dir, *, timeout=300, busy=True, **kw):
    """Start every node in its own process (and a busy one), wait for the verdict."""
    # ROOT first, then the ROS paths of the sourced setup (rclpy, the message packages)
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id()),
           "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT),
                                                       os.environ.get("PYTHONPATH")]))}
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    node = rclpy.create_node("verdict_listener", context=ctx)
    verdicts = []
    node.create_subscription(String, TOPIC_VERDICT, lambda m: verdicts.append(
        json.loads(m.data)), START_QOS)
    procs = []
    try:
        if busy:
            procs.append(subprocess.Popen([sys.executable, "-c", "while 1: pass"]))
        for cmd in deploy_processes(run_dir, **kw):
            procs.append(subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE))
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + timeout
        while not verdicts:
            if time.monotonic() > deadline:
                raise AssertionError(f"no verdict within {timeout} s")
            dead = [p for p in procs[1:] if p.poll() is not None]
            if dead:
                raise AssertionError(f"a node exited: {dead[0].args[:3]}: "
                                     f"{dead[0].stderr.read().decode()[-2000:]}")
            executor.spin_once(timeout_sec=0.1)
        return verdicts[-1]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        node.destroy_node()
        ctx.try_shutdown()


@pytest.mark.parametrize("which", ["consensus", "navigation"])
def test_lockstep_verdict_is_exact_with_every_node_in_its_own_process(which, consensus_run,
                                                                      nav_run):
    run_dir, _ = consensus_run if which == "consensus" else nav_run
    v = run_deployment(run_dir)
    assert cli.main(["evaluate", str(run_dir), "--runs", "1"]) == 0
    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    assert v["held_samples"] == 0 and v["held_inputs"] == 0 and v["exact"] is True, v
    assert v["robustness"] == pytest.approx(evaluation["robustness_mean"], abs=1e-9)
    assert v["cost"] == pytest.approx(evaluation["cost_mean"], abs=1e-9)


def test_unicycles_in_their_own_processes_are_the_plain_lockstep_loop(nav_run):
    """No evaluate figure for unicycles (it rolls out the holonomic model): the reference is
    the same deployment without ROS, ``deploy.plant.lockstep_rollout``.
    """
    from stl_pi2_ros.deploy.controller import CommandSettings
    from stl_pi2_ros.deploy.plant import PlantCore, lockstep_rollout

    run_dir, _ = nav_run
    run = load_run(run_dir)
    ref = lockstep_rollout(run, PlantCore(run.scenario, robot_model="unicycle",
                                          add_drift=False, look_ahead=0.1),
                           CommandSettings(cmd_mode="unicycle", look_ahead=0.1),
                           add_drift=True, look_ahead=0.1).verdict
    v = run_deployment(run_dir, mode="unicycle")
    assert v["held_samples"] == 0 and v["exact"] is True, v
    assert v["robustness"] == pytest.approx(ref["robustness"], abs=1e-9)
    assert v["cost"] == pytest.approx(ref["cost"], abs=1e-9)

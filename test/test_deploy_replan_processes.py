"""Replanning through the ROS graph, every node in its own process, as users run it.

* ``ros2 launch stl_pi2_ros deploy.launch.py ... replan:=true lockstep:=true`` reproduces
  ``stl-pi2 evaluate RUN --replan`` for the same seed, latency, noise and start offset, within
  1e-9 (consensus and navigation; few samples to keep it short): the replanner node and the
  one-process evaluation share ``deploy.ReplanLoop``, and the plant draws evaluate's streams;
* the deploy controllers' lifecycle with a replanner: unconfigured, the plant waits for them
  (the replanner's pre-start plan is out already); configured and activated by hand, the
  deployment runs and its verdict is evaluate's;
* a replanner killed (SIGKILL) mid-run leaves the robots on its last plan, the plant goes on
  without it, and the verdict comes: equal to the one-process run whose replanner stops after
  the plans the controllers applied.

Slow (processes start and compile their kernels). Needs Jazzy sourced; the first test needs
the package built for ``ros2 launch`` (``colcon build --symlink-install`` of this tree).
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from std_msgs.msg import Float64MultiArray, String  # noqa: E402

from stl_pi2_ros import cli  # noqa: E402
from stl_pi2_ros.core.conditions import Conditions  # noqa: E402
from stl_pi2_ros.core.streams import evaluation_offset_rng, evaluation_rng  # noqa: E402
from stl_pi2_ros.deploy.closed_loop import closed_loop  # noqa: E402
from stl_pi2_ros.deploy.replan import ReplanSettings, Replanner  # noqa: E402
from stl_pi2_ros.deploy.run import load_run  # noqa: E402
from stl_pi2_ros.nodes.deploy_common import (PLAN_QOS, START_QOS, TOPIC_PLAN,  # noqa: E402
                                             TOPIC_VERDICT, controller_remaps, monitor_remaps)
from stl_pi2_ros.training.deployment import starts  # noqa: E402

from ros_domain import domain_id  # noqa: E402
from test_deploy_processes import node_cmd  # noqa: E402

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
#: few samples and iterations: the equality holds for any settings, the time does not
SMALL = {"replan_samples": 6, "replan_iterations": 1, "replan_initial_iterations": 3}
#: (latency s, noise std m/s, start offset m, seed) per scenario
CONDITIONS = {"consensus": (0.05, 0.2, 0.05, 2), "navigation": (0.0, 0.2, 0.1, 3)}


def evaluate_replan_cli(run_dir, conditions, settings):
    """``stl-pi2 evaluate RUN --runs 1 --replan ...`` (on a copy); its evaluation.json."""
    latency, noise, offset, seed = conditions
    args = ["evaluate", str(run_dir), "--runs", "1", "--seed", str(seed), "--latency",
            str(latency), "--noise", str(noise), "--start-offset", str(offset), "--replan",
            "--quiet"]
    for k, v in settings.items():
        args += [f"--{k.replace('_', '-')}", str(v)]
    assert cli.main(args) == 0
    return json.loads((Path(run_dir) / "evaluation.json").read_text())


class Listener:
    """A node in its own context: the verdict, the plans, lifecycle clients."""

    def __init__(self):
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id())
        self.node = rclpy.create_node("replan_test_listener", context=self.ctx)
        self.verdicts, self.plans = [], []
        self.node.create_subscription(String, TOPIC_VERDICT, lambda m: self.verdicts.append(
            json.loads(m.data)), START_QOS)
        self.node.create_subscription(Float64MultiArray, TOPIC_PLAN,
                                      lambda m: self.plans.append(m), PLAN_QOS)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout, what, procs=()):
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"{what}: not within {timeout} s")
            for p in procs:
                if p.poll() is not None and p.returncode not in (0, -9):
                    raise AssertionError(f"a node exited ({p.returncode}): {p.args[:6]}")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        self.node.destroy_node()
        self.ctx.try_shutdown()


def env():
    return {**os.environ, "ROS_DOMAIN_ID": str(domain_id()),
            "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT),
                                                        os.environ.get("PYTHONPATH")]))}


def replan_processes(run_dir, conditions, settings, *, autostart=True):
    """``{name: command}`` of what ``deploy.launch.py replan:=true lockstep:=true`` runs."""
    latency, noise, offset, seed = conditions
    robots = load_run(run_dir).scenario.robots
    common = {"run_dir": str(run_dir), "use_sim_time": True, "sync": True}
    delayed = [(f"/{r}/pose", f"/{r}/pose_delayed") for r in robots] if latency else []
    cmds = {"monitor": node_cmd("monitor", {**common, "plan_stats": True}, name="monitor",
                                remaps=monitor_remaps())}
    for r in robots:
        cmds[r] = node_cmd("deploy_controller", {
            **common, "robot": r, "add_drift": False, "autostart": autostart,
            "wait_for_replanner": True}, name="deploy_controller", namespace=f"/{r}",
            remaps=controller_remaps(r) + delayed)
    cmds["replanner"] = node_cmd("replanner", {**common, **settings, "seed": seed,
                                               "latency": latency}, name="replanner")
    cmds["plant"] = node_cmd("plant", {
        "run_dir": str(run_dir), "add_drift": True, "noise": noise > 0, "noise_std": noise,
        "start_offset": offset, "latency": latency, "seed": seed, "lockstep": True,
        "wait_for_replanner": True}, name="plant")
    return cmds


def start(cmds, logs):
    """Start every node, its output to ``logs/<name>.log`` (a pipe nobody reads would fill)."""
    logs.mkdir(exist_ok=True)
    return {name: subprocess.Popen(cmd, env=env(), cwd=ROOT, stdout=subprocess.DEVNULL,
                                   stderr=open(logs / f"{name}.log", "w"))
            for name, cmd in cmds.items()}


def tails(logs) -> str:
    return "\n".join(f"== {p.name}\n" + "\n".join(p.read_text().splitlines()[-6:])
                     for p in sorted(logs.glob("*.log")))


def stop(procs):
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs.values():
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


MONITOR_VERDICT = "[monitor]: verdict: "


def logged_verdict(out: str) -> dict:
    """Return the verdict the monitor logged in a launch's output ``out``."""
    line = next((x for x in out.splitlines() if MONITOR_VERDICT in x), None)
    assert line is not None, out[-3000:]
    return json.loads(line.split(MONITOR_VERDICT, 1)[1])


def assert_is_evaluation(v, ev):
    assert v["exact"] and v["held_samples"] == 0 and v["held_inputs"] == 0, v
    assert v["robustness"] == pytest.approx(ev["robustness"][0], abs=1e-9)
    assert v["cost"] == pytest.approx(ev["cost"][0], abs=1e-9)
    assert v["replans"] == ev["replan"]["replans"], (v, ev["replan"])
    assert v["plan_latency_ms"] == ev["replan"]["plan_latency_ms"]
    assert v["plan_stats_missing"] == []
    assert not any(v["rejected_poses"].values()), v     # the start poses included


@pytest.mark.skipif(shutil.which("ros2") is None, reason="ros2 launch is not on PATH")
@pytest.mark.parametrize("which,per_process", [("consensus", 1), ("navigation", 1),
                                               ("consensus", 3)])
def test_replan_lockstep_launch_reproduces_evaluate_replan(which, per_process, consensus_run,
                                                           nav_run, run_copy):
    """``per_process`` 3: the three robots' controllers in one process (``deploy_controllers``)."""
    run_dir = run_copy((consensus_run if which == "consensus" else nav_run)[0])
    latency, noise, offset, seed = cond = CONDITIONS[which]
    ev = evaluate_replan_cli(run_dir, cond, SMALL)
    listener = Listener()
    args = [f"run_dir:={run_dir}", "plant:=true", "lockstep:=true", "replan:=true",
            f"noise:={'true' if noise else 'false'}", f"noise_std:={noise}",
            f"start_offset:={offset}", f"latency:={latency}", f"seed:={seed}"]
    args += [f"{k}:={v}" for k, v in SMALL.items()] + [f"robots_per_process:={per_process}"]
    log = tempfile.TemporaryFile("w+")          # a file, not a pipe nobody reads
    proc = subprocess.Popen(["ros2", "launch", "stl_pi2_ros", "deploy.launch.py", *args],
                            env={**os.environ, "ROS_DOMAIN_ID": str(domain_id())},
                            stdout=log, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        # the verdict on /monitor/verdict; or, if the launch ended first (the monitor gone
        # before this listener matched it, seen once in a run of the whole file), the verdict
        # the monitor logged: the same JSON
        listener.spin_until(lambda: listener.verdicts or proc.poll() == 0, 300, "the verdict",
                            procs=[proc])
        if listener.verdicts:
            v = listener.verdicts[-1]
        else:
            log.seek(0)
            v = logged_verdict(log.read())
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        listener.close()
    assert_is_evaluation(v, ev)
    assert v["replans"] > 1


def test_the_controllers_lifecycle_with_a_replanner(nav_run, run_copy):
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    run_dir = run_copy(nav_run[0])
    cond = CONDITIONS["navigation"]
    ev = evaluate_replan_cli(run_dir, cond, SMALL)
    robots = load_run(run_dir).scenario.robots
    listener = Listener()
    logs = run_dir.parent / "logs"
    procs = start(replan_processes(run_dir, cond, SMALL, autostart=False), logs)
    try:
        node = listener.node
        change = {r: node.create_client(ChangeState, f"/{r}/deploy_controller/change_state")
                  for r in robots}
        get = {r: node.create_client(GetState, f"/{r}/deploy_controller/get_state")
               for r in robots}

        def call(client, request):
            future = client.call_async(request)
            listener.spin_until(future.done, 60, "a lifecycle service call")
            return future.result()

        listener.spin_until(lambda: all(c.service_is_ready() for c in
                                        [*change.values(), *get.values()]), 60,
                            "the lifecycle services", procs=procs.values())
        # the replanner plans before the start; unconfigured controllers hold the plant
        listener.spin_until(lambda: listener.plans, 120, "the pre-start plan",
                            procs=procs.values())
        time.sleep(1.0)
        listener.executor.spin_once(timeout_sec=0.1)
        assert not listener.verdicts and len(listener.plans) == 1
        for r in robots:
            assert call(get[r], GetState.Request()).current_state.id == \
                State.PRIMARY_STATE_UNCONFIGURED
            for t in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                assert call(change[r], ChangeState.Request(
                    transition=Transition(id=t))).success
            assert call(get[r], GetState.Request()).current_state.id == \
                State.PRIMARY_STATE_ACTIVE
        try:
            listener.spin_until(lambda: listener.verdicts, 300, "the verdict",
                                procs=procs.values())
        except AssertionError as e:
            raise AssertionError(f"{e}\n{tails(logs)}") from None
        assert_is_evaluation(listener.verdicts[-1], ev)
        for r in robots:                                # deactivate: one zero command, stop
            assert call(change[r], ChangeState.Request(
                transition=Transition(id=Transition.TRANSITION_DEACTIVATE))).success
    finally:
        stop(procs)
        listener.close()


class StoppingReplanner(Replanner):
    """A replanner that stops after ``cycles`` cycles (what a killed one leaves behind)."""

    def __init__(self, *args, cycles, **kw):
        super().__init__(*args, **kw)
        self.stop_after = cycles

    def replan(self, x_obs, u_sent, first_step=None, deadline=None):
        if self.cycles >= self.stop_after:
            return None
        return super().replan(x_obs, u_sent, first_step=first_step, deadline=deadline)


def test_a_killed_replanner_leaves_the_last_plan_and_the_verdict_comes(nav_run, run_copy):
    run_dir = run_copy(nav_run[0])
    latency, noise, offset, seed = cond = CONDITIONS["navigation"]
    settings = {**SMALL, "replan_period": 0.1}
    listener = Listener()
    logs = run_dir.parent / "logs"
    procs = start(replan_processes(run_dir, cond, settings), logs)
    try:
        listener.spin_until(lambda: len(listener.plans) >= 6, 120, "six plans",
                            procs=procs.values())
        procs["replanner"].kill()                       # SIGKILL: no goodbye to the graph
        procs["replanner"].wait(10)
        try:
            listener.spin_until(lambda: listener.verdicts, 240, "the verdict after the kill",
                                procs=[p for n, p in procs.items() if n != "replanner"])
        except AssertionError as e:
            raise AssertionError(f"{e}\n{tails(logs)}") from None
        v = listener.verdicts[-1]
    finally:
        stop(procs)
        listener.close()
    run = load_run(run_dir)
    s = run.scenario
    # the one-process run whose replanner stops after those plans: the same trace
    c = Conditions(latency=latency, noise_std=noise, start_offset=offset)
    rp = StoppingReplanner(s, run.law, run.kff, ReplanSettings(**settings), seed=seed,
                           cycles=v["replans"])
    full = 1 + len(range(rp.period, s.T - rp.delay, rp.period))   # a whole run's plans
    # killed right after the listener heard its sixth plan: a SIGKILL can cut the delivery of
    # that plan to the controllers, so they applied five or six
    assert 5 <= v["replans"] < full - 5, (v, full)
    assert set(v["replans_per_robot"].values()) == {v["replans"]}
    assert v["exact"], v
    x, u, book = closed_loop(s, run.law, run.kff,
                             x0=starts(s, c, evaluation_offset_rng(seed), 1)[0],
                             noise=c.noise(evaluation_rng(seed), 1, s.T, s.R)[0],
                             replanner=rp)
    assert book.replans == v["replans"]
    rho_psi, _, rho = s.task.evaluate(x[None])
    assert v["robustness"] == pytest.approx(float(rho[0]), abs=1e-9)
    assert v["cost"] == pytest.approx(float(s.cost(x[None], u[None], rho_psi=rho_psi)[0]),
                                      abs=1e-9)
    assert np.isfinite(v["plan_latency_ms"]["max"])


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-m", "slow", "-x", "-q"]))

"""Deployments under a scenario's ``deployment:`` conditions, run as a user runs them.

``ros2 launch stl_pi2_ros deploy.launch.py ... lockstep:=true`` (every node its own process),
once per seed, and compared with ``stl-pi2 evaluate --deployment``.

Used by test/test_deploy_conditions_graph.py and, for the figures of docs/robustness.md
("Through the ROS graph"), as a script::

    python test/graph_conditions.py RUN_DIR RUNS [FIRST_SEED]

The comparison: the share of launches with ``rho >= rho_min`` against evaluate's
``share_rho_min`` ``p`` (binomial, ``3 sqrt(p (1 - p) / R) + 1 / R``), the launches' mean cost
against ``cost_mean`` (normal, ``3 cost_std / sqrt(R)``), and their mean robustness against
``robustness_mean`` likewise (with ``share_rho_min`` near 1 the share alone says little).
"""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def launch_args(run_dir, conditions, seed):
    """Return the ``deploy.launch.py`` arguments of one deployment under ``conditions``."""
    noise = conditions["noise_std"]
    std = noise if isinstance(noise, (int, float)) else max(noise)
    return [f"run_dir:={run_dir}", "plant:=true", "lockstep:=true",
            f"noise:={'true' if std > 0 else 'false'}", f"noise_std:={float(std)}",
            f"start_offset:={float(conditions['start_offset'])}",
            f"latency:={float(conditions['latency'])}", f"seed:={seed}"]


def launch_once(run_dir, conditions, seed, *, domain, timeout=240.0):
    """One ``ros2 launch`` with its own listener; the monitor's verdict (a dict)."""
    import rclpy
    from std_msgs.msg import String

    from stl_pi2_ros.nodes.deploy_common import START_QOS, TOPIC_VERDICT
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("verdict_listener", context=ctx)
    verdicts = []
    node.create_subscription(String, TOPIC_VERDICT,
                             lambda m: verdicts.append(json.loads(m.data)), START_QOS)
    proc = subprocess.Popen(["ros2", "launch", "stl_pi2_ros", "deploy.launch.py",
                             *launch_args(run_dir, conditions, seed)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + timeout
        while not verdicts:
            if time.monotonic() > deadline:
                raise TimeoutError(f"seed {seed}: no verdict within {timeout} s")
            if proc.poll() is not None:
                raise RuntimeError(f"seed {seed}: the launch exited: "
                                   f"{proc.stderr.read().decode()[-2000:]}")
            executor.spin_once(timeout_sec=0.1)
        return verdicts[-1]
    finally:
        # the launch and the nodes it started (its own session): SIGINT, as Ctrl-C does
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        node.destroy_node()
        ctx.try_shutdown()


def evaluate_deployment(run_dir, runs=1000):
    """``stl-pi2 evaluate RUN_DIR --deployment --runs N``: its evaluation.json as a dict."""
    from stl_pi2_ros import cli
    if cli.main(["evaluate", str(run_dir), "--deployment", "--runs", str(runs)]) != 0:
        raise RuntimeError("stl-pi2 evaluate --deployment failed")
    return json.loads((Path(run_dir) / "evaluation.json").read_text())


def compare(verdicts, evaluation, rho_min):
    """Return the launches' figures beside evaluate's, with the allowed differences."""
    R = len(verdicts)
    rho = [v["robustness"] for v in verdicts]
    cost = [v["cost"] for v in verdicts]
    p = evaluation["share_rho_min"]
    share = sum(r >= rho_min for r in rho) / R
    mean_c = sum(cost) / R
    return {"runs": R, "share_rho_min": share, "evaluate_share_rho_min": p,
            "share_tol": 3.0 * math.sqrt(p * (1.0 - p) / R) + 1.0 / R,
            "cost_mean": mean_c, "evaluate_cost_mean": evaluation["cost_mean"],
            "cost_tol": 3.0 * evaluation["cost_std"] / math.sqrt(R) + 1e-9,
            "rho_mean": sum(rho) / R, "evaluate_rho_mean": evaluation["robustness_mean"],
            "rho_tol": 3.0 * evaluation["robustness_std"] / math.sqrt(R) + 1e-9,
            "held_samples_max": max(v["held_samples"] for v in verdicts),
            "rho": rho, "cost": cost}


def main(argv):
    sys.path.insert(0, str(ROOT / "test"))
    from ros_domain import domain_id

    from stl_pi2_ros.deploy.run import load_run
    run_dir, runs = Path(argv[0]).resolve(), int(argv[1])
    first = int(argv[2]) if len(argv) > 2 else 0
    run = load_run(run_dir)
    evaluation = evaluate_deployment(run_dir)
    conditions = evaluation["conditions"]
    verdicts = []
    for seed in range(first, first + runs):
        t0 = time.monotonic()
        verdicts.append(launch_once(run_dir, conditions, seed, domain=domain_id()))
        print(f"seed {seed}: rho {verdicts[-1]['robustness']:.5f} cost "
              f"{verdicts[-1]['cost']:.4f} held {verdicts[-1]['held_samples']} "
              f"({time.monotonic() - t0:.0f} s)", flush=True)
    out = compare(verdicts, evaluation, run.scenario.rho_min)
    out["conditions"] = conditions
    print(json.dumps({k: v for k, v in out.items() if k not in ("rho", "cost")}, indent=1))
    (run_dir / "graph_conditions.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])

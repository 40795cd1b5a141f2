"""Real-time deployment as a user launches it: verdicts, held samples, command latency, plans.

    python benchmarks/bench_deploy_realtime.py RUN_DIR [--runs 10] [--timeout 120] \
        [--busy N] [-- LAUNCH_ARG:=VALUE ...]

Runs ``ros2 launch stl_pi2_ros deploy.launch.py run_dir:=RUN_DIR plant:=true ...`` (real
time, the plant's default noise unless given) ``--runs`` times, one after the other, with a
listener in this process that records

* the monitor's ``/monitor/verdict``: ``satisfied``, ``robustness``, ``held_samples``,
  ``held_inputs`` and, with ``replan:=true``, ``replans``, ``plan_latency_ms`` and
  ``plan_gap_max_ms`` (the longest time between two plans taking effect at a controller:
  the replanning rate "throughout" is ``1000 / plan_gap_max_ms``);
* the **command latency** of every robot: the listener's receive time of each
  ``/<robot>/cmd_vel`` (``TwistStamped``) minus its stamp ``t_0 + k dt`` (the time its step
  began): how late the command of a step is, the controller's reaction included;
* with ``replan:=true``, the plans on ``/deploy/plan`` (a KEEP_ALL reader: every one): their
  count, when they arrive (``plan_arrival_ms``: receipt minus the plan's stamp, the time of
  the step its delay ``a dt`` counts from; a plan that arrives after ``a dt`` plus the
  controllers' reaction takes effect a step late) and the longest gap between the stamps of
  two consecutive cycles (longer than the period only where a cycle gave its scheduled step
  up).

``--busy N`` runs N busy loops (Python processes that only spin) beside the launches, for the
whole series: a load that can be reproduced, to see how a deployment copes with a machine
shared with other work.

The listener is one more process on the machine (it takes every command); the figures
include its load. Needs Jazzy sourced and the package built (``colcon build
--symlink-install``), ``ROS_DOMAIN_ID`` set to a domain nobody else uses. The load average
is printed with the figures: real-time figures mean little on a loaded machine.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np


def one_launch(run_dir, extra, robots, timeout):
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from std_msgs.msg import Float64MultiArray, String

    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from stl_pi2_ros.graph.protocol import PlanHeader
    from stl_pi2_ros.nodes.common import decode
    from stl_pi2_ros.nodes.deploy_common import CMD_QOS, START_QOS, TOPIC_PLAN, TOPIC_VERDICT
    every_plan = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)

    ctx = rclpy.context.Context()
    rclpy.init(args=[], context=ctx)
    node = rclpy.create_node("bench_listener", context=ctx)
    verdicts, lat, plans, arrivals = [], {r: [] for r in robots}, [], []

    def on_cmd(r, msg):
        now = time.time_ns()
        st = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        lat[r].append((now - st) / 1e6)

    node.create_subscription(String, TOPIC_VERDICT,
                             lambda m: verdicts.append(json.loads(m.data)), START_QOS)
    for r in robots:
        node.create_subscription(TwistStamped, f"/{r}/cmd_vel",
                                 lambda m, r=r: on_cmd(r, m), CMD_QOS)

    def on_plan(msg):
        now = time.time_ns()
        h, _ = decode(PlanHeader, msg)
        if h is not None and h.first_step > 0:          # the pre-start plan has no stamp
            st = h.stamp_sec * 1_000_000_000 + h.stamp_nanosec
            plans.append(st / 1e9)
            arrivals.append((now - st) / 1e6)

    node.create_subscription(Float64MultiArray, TOPIC_PLAN, on_plan, every_plan)
    proc = subprocess.Popen(["ros2", "launch", "stl_pi2_ros", "deploy.launch.py",
                             f"run_dir:={run_dir}", "plant:=true", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + timeout
        while not verdicts:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no verdict within {timeout} s")
            if proc.poll() is not None:
                raise RuntimeError(proc.stderr.read().decode()[-2000:])
            ex.spin_once(timeout_sec=0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        node.destroy_node()
        ctx.try_shutdown()
    v = verdicts[-1]
    gaps = np.diff(sorted(plans)) if len(plans) > 1 else np.array([np.nan])
    return {"satisfied": v["satisfied"], "robustness": v["robustness"],
            "held_samples": v["held_samples"], "held_inputs": v.get("held_inputs"),
            "replans": v.get("replans"), "plan_latency_ms": v.get("plan_latency_ms"),
            "plan_gap_max_ms": v.get("plan_gap_max_ms"),
            "cmd_latency_ms": latency_summary(lat),
            "plan_arrival_ms": spread(arrivals),
            "plans": len(plans) + 1, "plan_gap_max_s": float(np.max(gaps))}


def latency_summary(lat: dict) -> dict | None:
    """``{median, p95, max}`` (ms) of every robot's commands, or None if none arrived.

    The last command of each robot (the stop after the horizon) is left out: the steps
    ``0..T-1`` only. None when no ``cmd_vel`` reached the listener (another launch in the
    same ``ROS_DOMAIN_ID`` took the start, or the controllers never activated): the run's
    verdict is then reported without a latency rather than lost.
    """
    parts = [np.asarray(x[:-1]) for x in lat.values() if len(x) > 1]
    return spread(np.concatenate(parts)) if parts else None


def spread(values) -> dict | None:
    """``{median, p95, max}`` of ``values``, or None if there are none."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return None
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}


@contextlib.contextmanager
def busy_loops(n: int):
    """``n`` processes that only spin, for as long as the block runs (``--busy``)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--timeout", type=float, default=120.0)
    p.add_argument("--busy", type=int, default=0, metavar="N",
                   help="busy loops beside the launches (a reproducible load)")
    args = p.parse_args(argv)
    if args.busy < 0:
        p.error(f"--busy {args.busy}: expected a count >= 0")
    from stl_pi2_ros.deploy.run import load_run
    run_dir = os.path.abspath(args.run_dir)
    robots = load_run(run_dir).scenario.robots
    print(f"load average before: {os.getloadavg()}; launch args: {extra}; busy loops: "
          f"{args.busy}", flush=True)
    out = []
    with busy_loops(args.busy):
        for i in range(args.runs):
            t0 = time.monotonic()
            r = one_launch(run_dir, extra, robots, args.timeout)
            r["load"] = os.getloadavg()[0]
            out.append(r)
            print(f"run {i}: {json.dumps(r)} ({time.monotonic() - t0:.0f} s)", flush=True)
    sat = sum(r["satisfied"] for r in out)
    held = [r["held_samples"] for r in out]
    timed = [r["cmd_latency_ms"] for r in out if r["cmd_latency_ms"] is not None]
    med = [c["median"] for c in timed]
    latency = ("no cmd_vel reached the listener in any run" if not timed else
               f"command latency median {np.median(med):.2f} ms (runs' medians "
               f"{min(med):.2f}-{max(med):.2f}), worst p95 "
               f"{max(c['p95'] for c in timed):.2f} ms"
               + (f" ({len(out) - len(timed)} runs without any cmd_vel)"
                  if len(timed) < len(out) else ""))
    effect = [r["plan_gap_max_ms"] for r in out if r["plan_gap_max_ms"] is not None]
    effect = (f"{min(effect):.0f}-{max(effect):.0f} ms (runs' longest)" if effect
              else "- (no plan took effect twice)")
    print(f"satisfied {sat} of {len(out)}; held_samples {min(held)}-{max(held)} "
          f"(median {np.median(held):g}); {latency}; longest time between two plans "
          f"taking effect {effect}; longest gap between two cycles' stamps "
          f"{max(r['plan_gap_max_s'] for r in out):.3f} s; load average after: "
          f"{os.getloadavg()}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark of the ROS 2 node graph: lockstep step latency and a whole training's wall time.

Two measurements, each with one process per node on this machine (as ``ros2 launch`` runs
them), side by side:

1. **bare-protocol floor**: a simulator and one controller per robot that only exchange the
   lockstep messages (``Float64MultiArray`` with the same preamble and payload sizes, the
   next state published from the callback that completes a step), with no maths and no
   checks. This is what any Python node graph of this shape costs per step.
2. **the graph**: this package's ``simulator``, controllers and ``learner`` running a whole
   training (default: the consensus scenario, the paper's K = 50, N = 100, i.e. 51 batches
   of 1000 steps). The step latency is the simulator's own figure per batch (its
   ``batch_finished`` events on ``/sim/status``); the training wall time is from the first
   ``batch_started`` to the learner's exit, recording included.

Run (after ``source /opt/ros/jazzy/setup.bash``, or a workspace's ``install/setup.bash``)::

    python benchmarks/bench_graph.py [--scenario consensus.yaml] [--iterations 50]
                                     [--samples 100] [--floor-steps 2000] [--floor-repeat 3]
                                     [--out DIR] [--controller-param display_every:=0 ...]

Without rclpy it prints why and exits 0.
"""

from __future__ import annotations

import argparse
import array
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


# ----- the bare protocol (child processes) ---------------------------------------------------
def _floor_sim(args) -> None:
    import numpy as np
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from stl_pi2_ros.nodes.common import LOCKSTEP_QOS

    rclpy.init()
    node = Node("floor_simulator")
    R, B, n = args.robots, args.batch, 2 * args.robots
    pub = node.create_publisher(Float64MultiArray, "/floor/state", LOCKSTEP_QOS)
    state = np.zeros(5 + B * n)
    msg = Float64MultiArray()
    msg.layout.data_offset = 5
    msg.layout.dim = [MultiArrayDimension(label="rollout", size=B, stride=B * n),
                      MultiArrayDimension(label="state", size=n, stride=n)]
    got = {"step": 0, "answers": 0, "t0": 0.0, "done": False}

    def publish(step):
        state[2] = step
        data = array.array("d")
        data.frombytes(state.data.cast("B"))
        msg.data = data
        pub.publish(msg)

    def on_command(m):
        if int(m.data[2]) != got["step"]:
            return
        got["answers"] += 1
        if got["answers"] == R:
            got["answers"] = 0
            got["step"] += 1
            if got["step"] == args.steps:
                wall = time.perf_counter() - got["t0"]
                print(json.dumps({"steps": args.steps, "wall_s": wall,
                                  "step_ms": 1e3 * wall / args.steps}), flush=True)
                got["done"] = True
            else:
                publish(got["step"])

    subs = [node.create_subscription(Float64MultiArray, f"/floor/command{r}", on_command,
                                     LOCKSTEP_QOS) for r in range(R)]
    while not (pub.get_subscription_count() >= R and all(s.get_publisher_count() for s in subs)):
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    got["t0"] = time.perf_counter()
    publish(0)
    while not got["done"]:
        rclpy.spin_once(node, timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown()


def _floor_controller(args) -> None:
    import numpy as np
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from stl_pi2_ros.nodes.common import LOCKSTEP_QOS

    rclpy.init()
    node = Node(f"floor_controller{args.index}")
    B = args.batch
    pub = node.create_publisher(Float64MultiArray, f"/floor/command{args.index}", LOCKSTEP_QOS)
    out = np.zeros(5 + 2 * B)
    msg = Float64MultiArray()
    msg.layout.data_offset = 5
    msg.layout.dim = [MultiArrayDimension(label="rollout", size=B, stride=2 * B),
                      MultiArrayDimension(label="input", size=2, stride=2)]

    def on_state(m):
        x = np.frombuffer(m.data, np.float64)
        out[2] = x[2]
        data = array.array("d")
        data.frombytes(out.data.cast("B"))
        msg.data = data
        pub.publish(msg)

    node.create_subscription(Float64MultiArray, "/floor/state", on_state, LOCKSTEP_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


# ----- the parent ----------------------------------------------------------------------------
def _env(domain: int) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def measure_floor(robots: int, batch: int, steps: int, domain: int) -> dict:
    env = _env(domain)
    me = [sys.executable, str(Path(__file__).resolve())]
    common = ["--robots", str(robots), "--batch", str(batch), "--floor-steps", str(steps)]
    ctrls = [subprocess.Popen(me + ["--role", "floor-controller", "--index", str(r)] + common,
                              env=env, stdout=subprocess.DEVNULL)
             for r in range(robots)]
    try:
        out = subprocess.run(me + ["--role", "floor-sim"] + common, env=env, check=True,
                             capture_output=True, text=True, timeout=600).stdout
    finally:
        _stop(ctrls)
    return json.loads(out.strip().splitlines()[-1])


def measure_graph(scenario: str, iterations: int, samples: int, seed: int, out_dir: Path,
                  domain: int, extra: dict | None = None) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from stl_pi2_ros import load_scenario
    from stl_pi2_ros.nodes.common import EVENTS_QOS, resolve_scenario
    from stl_pi2_ros.protocol import TOPIC_STATUS

    path = str(resolve_scenario(scenario))
    robots = load_scenario(path).robots
    env = _env(domain)
    extra = extra or {}

    def more(role):
        return [a for kv in extra.get(role, []) for a in ("-p", kv)]

    py = [sys.executable, "-m"]
    sim_cmd = py + ["stl_pi2_ros.nodes.simulator", "--ros-args", "-p", f"scenario:={path}",
                    "-p", "step_timeout:=30.0"] + more("simulator")
    ctrl_cmds = [py + ["stl_pi2_ros.nodes.controller", "--ros-args", "-r", f"__ns:=/{r}",
                       "-r", "__node:=controller", "-p", f"scenario:={path}",
                       "-p", "use_sim_time:=true"] + more("controller") for r in robots]
    learner_cmd = py + ["stl_pi2_ros.nodes.learner", "--ros-args", "-p", f"scenario:={path}",
                        "-p", "use_sim_time:=true", "-p", f"iterations:={iterations}",
                        "-p", f"samples:={samples}", "-p", f"seed:={seed}",
                        "-p", f"out_dir:={out_dir}", "-p", "batch_timeout:=600.0"
                        ] + more("learner")

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_observer", context=ctx)
    events = []
    node.create_subscription(String, TOPIC_STATUS, lambda m: events.append(
        (time.perf_counter(), json.loads(m.data))), EVENTS_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    t_launch = time.perf_counter()
    procs = [subprocess.Popen(sim_cmd, env=env, stderr=subprocess.DEVNULL)]
    procs += [subprocess.Popen(c, env=env, stderr=subprocess.DEVNULL) for c in ctrl_cmds]
    learner = subprocess.Popen(learner_cmd, env=env, stderr=subprocess.PIPE, text=True)
    procs.append(learner)
    try:
        while learner.poll() is None:
            executor.spin_once(timeout_sec=0.1)
        t_end = time.perf_counter()
        for _ in range(10):                       # the last events
            executor.spin_once(timeout_sec=0.05)
    finally:
        _stop(procs)
        executor.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
    err = learner.stderr.read()
    if learner.returncode != 0:
        raise RuntimeError(f"the learner exited with {learner.returncode}:\n{err[-3000:]}")
    started = [t for t, e in events if e["event"] == "batch_started"]
    finished = [e for _, e in events if e["event"] == "batch_finished"]
    summary = json.loads((out_dir / "summary.json").read_text())
    train = [e["step_ms"] for e in finished if e["B"] > 1]
    return {"robots": len(robots), "batches": len(finished), "T": finished[0]["T"],
            "B": finished[0]["B"], "step_ms_median": statistics.median(train),
            "step_ms_min": min(train), "step_ms_max": max(train),
            "step_ms_final_B1": finished[-1]["step_ms"],
            "lockstep_s": sum(e["wall_s"] for e in finished),
            "training_s": t_end - started[0], "startup_s": started[0] - t_launch,
            "status": summary["status"], "episodes": len(summary["episodes"]),
            "final_cost": summary["final"]["cost"],
            "final_robustness": summary["final"]["robustness"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="consensus.yaml")
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--floor-steps", type=int, default=2000)
    ap.add_argument("--floor-repeat", type=int, default=3,
                    help="floor measurements (the median is the floor)")
    ap.add_argument("--out", default=None, help="run directory (default: a temporary one)")
    ap.add_argument("--skip-graph", action="store_true", help="only the floor")
    for role in ("simulator", "controller", "learner"):
        ap.add_argument(f"--{role}-param", action="append", default=[], metavar="NAME:=VALUE",
                        help=f"extra parameter of the {role} node(s), e.g. "
                             f"{'display_every:=0' if role != 'learner' else 'record_every:=-1'}")
    ap.add_argument("--role", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--robots", type=int, default=3, help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=101, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    try:
        import rclpy  # noqa: F401
        import std_msgs.msg  # noqa: F401
    except ImportError as e:
        print(f"bench_graph: skipped, rclpy is not importable ({e}); source a ROS 2 Jazzy "
              f"setup.bash first")
        return 0
    if args.role == "floor-sim":
        args.steps = args.floor_steps
        _floor_sim(args)
        return 0
    if args.role == "floor-controller":
        _floor_controller(args)
        return 0

    from stl_pi2_ros import load_scenario
    from stl_pi2_ros.nodes.common import resolve_scenario

    s = load_scenario(resolve_scenario(args.scenario))
    domain = random.randrange(150, 230)
    B = args.samples + 1
    print(f"scenario {s.name}: {s.R} robots, T = {s.T} steps, B = {B} rollouts "
          f"(K = {args.iterations}, N = {args.samples}); {os.cpu_count()} CPUs; "
          f"RMW {os.environ.get('RMW_IMPLEMENTATION', 'default')}; one process per node")
    runs = sorted(measure_floor(s.R, B, args.floor_steps, domain)["step_ms"]
                  for _ in range(max(1, args.floor_repeat)))
    floor = {"step_ms": statistics.median(runs), "steps": args.floor_steps}
    print(f"bare-protocol floor: {floor['step_ms']:.3f} ms per step, median of {len(runs)} "
          f"runs of {floor['steps']} steps (min {runs[0]:.3f}, max {runs[-1]:.3f}); "
          f"1 simulator + {s.R} controllers, B = {B}")
    if args.skip_graph:
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "run"
        g = measure_graph(args.scenario, args.iterations, args.samples, args.seed, out, domain,
                          {"simulator": args.simulator_param,
                           "controller": args.controller_param,
                           "learner": args.learner_param})
    steps = g["batches"] * g["T"]
    print(f"graph lockstep: {g['step_ms_median']:.3f} ms per step median over the training "
          f"batches (min {g['step_ms_min']:.3f}, max {g['step_ms_max']:.3f}; final batch "
          f"with B = 1: {g['step_ms_final_B1']:.3f}); ratio to the floor "
          f"{g['step_ms_median'] / floor['step_ms']:.2f}")
    print(f"training through the graph: {g['training_s']:.1f} s wall for {g['batches']} "
          f"batches ({steps} steps; lockstep {g['lockstep_s']:.1f} s, learner and recording "
          f"{g['training_s'] - g['lockstep_s']:.1f} s; startup {g['startup_s']:.1f} s before); "
          f"floor x steps = {floor['step_ms'] * steps / 1e3:.1f} s")
    print(f"result: {g['status']}, {g['episodes']} episodes, cost {g['final_cost']:.4f}, "
          f"robustness {g['final_robustness']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

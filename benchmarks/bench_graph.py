"""Benchmark of the ROS 2 node graph: lockstep step latency and a whole training's wall time.

Two measurements, each with one process per node on this machine (as ``ros2 launch`` runs
them), side by side:

1. **bare-protocol floor**: a simulator and one controller per robot that only exchange the
   lockstep messages (``Float64MultiArray`` with the same header and payload sizes, the
   next state published from the callback that completes a step), with no maths and no
   checks. This is what any Python node graph of this shape costs per step.
2. **the graph**: this package's ``simulator``, controllers and ``learner`` running a whole
   training (default: the consensus scenario, the paper's K = 50, N = 100, i.e. 51 batches
   of 1000 steps). The step latency is the simulator's own figure per batch (its
   ``batch_finished`` events on ``/simulator/status``); the training wall time is from the first
   ``batch_started`` to the learner's exit, recording included.

Both for every configuration asked for: ``S`` shards (S simulators, each with its own
controllers and its share of the rows; the floor likewise), each node spinning in the
``single`` (``SingleThreadedExecutor``) or the ``events`` (``rclpy.experimental.EventsExecutor``,
falling back to ``single`` where this rclpy lacks it) executor, and ``central`` or ``robots``
learning, and ``--security off,on``: on runs every process of both measurements (the floor's
nodes too) in its own SROS2 enclave, Enforce (a keystore made per shard count with
``security.keystore.make_keystore``: the graph's grants plus the floor's), so the cost of
authentication and encryption is read off side by side. It ends with a Markdown table: floor,
graph, their ratio, training wall time.

Run (after ``source /opt/ros/jazzy/setup.bash``, or a workspace's ``install/setup.bash``)::

    python benchmarks/bench_graph.py [--scenario consensus.yaml] [-K 50] [-N 100]
                                     [-S 1,2] [--executor single,events]
                                     [--learning central,robots] [--floor-steps 2000]
                                     [--floor-repeat 3] [--floor-stages] [--domain ID] [--out DIR]
                                     [--controller-param display_every:=0 ...]
                                     [--security off,on]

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
def _executor(kind):
    from stl_pi2_ros.nodes.common import make_executor
    return make_executor(kind)


def _floor_scenario(args):
    """The scenario whose maths the staged floor's nodes run (``--floor-with maths``)."""
    from stl_pi2_ros import load_scenario
    from stl_pi2_ros.nodes.common import resolve_scenario

    return load_scenario(resolve_scenario(args.scenario))


def _floor_sim(args) -> None:
    import numpy as np
    import rclpy
    from rclpy.node import Node
    from rclpy.task import Future
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from stl_pi2_ros.nodes.common import LOCKSTEP_QOS

    rclpy.init()
    node = Node("floor_simulator", namespace=args.prefix or "/")
    R, B, n = args.robots, args.batch, 2 * args.robots
    pub = node.create_publisher(Float64MultiArray, "floor/state", LOCKSTEP_QOS)
    state = np.zeros(6 + B * n)              # a header as long as protocol.State's
    msg = Float64MultiArray()
    msg.layout.data_offset = 6
    msg.layout.dim = [MultiArrayDimension(label="rollout", size=B, stride=B * n),
                      MultiArrayDimension(label="state", size=n, stride=n)]
    got = {"step": 0, "answers": 0, "t0": 0.0}
    done = Future()

    # --floor-with protocol: the nodes' header encoding and decoding (protocol.py, common.py)
    # in place of the raw slots; maths: also the nodes' Euler step (Model.integrate)
    staged = args.floor_with != "bare"
    if staged:
        from stl_pi2_ros.nodes.common import decode, to_msg
        from stl_pi2_ros.graph.protocol import Command, State, encode
        model = _floor_scenario(args).model
        X, U = np.zeros((B, n)), np.zeros((B, n))

    def publish(step):
        if staged:
            to_msg(*encode(State(run=1, batch=1, epoch=1, step=step, sim_time=0.0), X), msg)
            pub.publish(msg)
            return
        state[4] = step
        data = array.array("d")
        data.frombytes(state.data.cast("B"))
        msg.data = data
        pub.publish(msg)

    def on_command(m):
        if staged:
            h, u_r = decode(Command, m)
            if h is None or h.step != got["step"]:
                return
            U[:, 2 * h.robot:2 * h.robot + 2] = u_r
            if args.floor_with == "maths" and got["answers"] == R - 1:
                X[...] = model.integrate(X, U, None)
        elif int(m.data[4]) != got["step"]:
            return
        got["answers"] += 1
        if got["answers"] == R:
            got["answers"] = 0
            got["step"] += 1
            if got["step"] == args.steps:
                wall = time.perf_counter() - got["t0"]
                print(json.dumps({"steps": args.steps, "wall_s": wall,
                                  "step_ms": 1e3 * wall / args.steps}), flush=True)
                done.set_result(True)
            else:
                publish(got["step"])

    subs = [node.create_subscription(Float64MultiArray, f"floor/command{r}", on_command,
                                     LOCKSTEP_QOS) for r in range(R)]
    while not (pub.get_subscription_count() >= R and all(s.get_publisher_count() for s in subs)):
        time.sleep(0.05)
    time.sleep(0.5)
    executor = _executor(args.executor)
    executor.add_node(node)
    # all shards start together: wait for the wall-clock second the parent named
    time.sleep(max(0.0, args.start_at - time.time()))
    got["t0"] = time.perf_counter()
    publish(0)
    executor.spin_until_future_complete(done)
    executor.shutdown()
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
    node = Node(f"floor_controller{args.index}", namespace=args.prefix or "/")
    B = args.batch
    pub = node.create_publisher(Float64MultiArray, f"floor/command{args.index}", LOCKSTEP_QOS)
    out = np.zeros(6 + 2 * B)
    msg = Float64MultiArray()
    msg.layout.data_offset = 6
    msg.layout.dim = [MultiArrayDimension(label="rollout", size=B, stride=2 * B),
                      MultiArrayDimension(label="input", size=2, stride=2)]

    staged = args.floor_with != "bare"          # as in _floor_sim; maths: the PPC commands
    if staged:
        from stl_pi2_ros.core.control_laws import LAW_PPC
        from stl_pi2_ros.nodes.common import decode, to_msg
        from stl_pi2_ros.graph.protocol import Command, State, encode
        sc = _floor_scenario(args)
        kff, r = np.zeros((B, 2 * args.robots)), args.index

    def on_state(m):
        if staged:
            h, x = decode(State, m)
            if args.floor_with == "maths":
                u = sc.model.commands(x, min(h.step, sc.T - 1), kff, LAW_PPC, robots=(r, r + 1))
            else:
                u = np.zeros((B, 2))
            to_msg(*encode(Command(run=1, batch=1, epoch=1, step=h.step, robot=r), u), msg)
            pub.publish(msg)
            return
        x = np.frombuffer(m.data, np.float64)
        out[4] = x[4]
        data = array.array("d")
        data.frombytes(out.data.cast("B"))
        msg.data = data
        pub.publish(msg)

    node.create_subscription(Float64MultiArray, "floor/state", on_state, LOCKSTEP_QOS)
    executor = _executor(args.executor)
    try:
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


# ----- the parent ----------------------------------------------------------------------------
def _env(domain: int, keystore=None, enclave: str | None = None) -> dict:
    """A child's environment; with ``keystore``, in ``enclave`` (Enforce)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_SECURITY_")}
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    if keystore is not None:
        from stl_pi2_ros.security.keystore import SECURITY_ENV
        env.update(SECURITY_ENV, ROS_SECURITY_KEYSTORE=str(keystore),
                   ROS_SECURITY_ENCLAVE_OVERRIDE=enclave)
    return env


def floor_grants(robots: int, shards: int) -> list:
    """The SROS2 grants of the floor's nodes (``_floor_sim``, ``_floor_controller``)."""
    from stl_pi2_ros.security.permissions import node_grant

    out = []
    for k in range(shards):
        p = f"/floor{k}"
        out.append(node_grant(f"{p}/floor_simulator", publish=[f"{p}/floor/state"],
                              subscribe=[f"{p}/floor/command{r}" for r in range(robots)]))
        out += [node_grant(f"{p}/floor_controller{r}", publish=[f"{p}/floor/command{r}"],
                           subscribe=[f"{p}/floor/state"]) for r in range(robots)]
    return out


def make_bench_keystore(directory: Path, robots, shards: int, domain: int) -> Path:
    """A keystore for the graph of ``robots`` with ``shards`` and the floor's nodes."""
    from stl_pi2_ros.security.keystore import make_keystore

    make_keystore(directory, robots, shards=shards, domain_id=domain,
                  extra=tuple(floor_grants(len(robots), shards)))
    return directory


def _enclave(node: str) -> str:
    from stl_pi2_ros.security.permissions import enclave_of
    return enclave_of(node)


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


def measure_floor(robots: int, batch: int, steps: int, domain: int, executor: str = "single",
                  shards: int = 1, floor_with: str = "bare",
                  scenario: str = "consensus.yaml", keystore=None) -> dict:
    """The bare protocol of ``shards`` simulators (each with ``robots`` controllers and its
    share of ``batch`` rows) at once; the step time is the slowest shard's. ``floor_with``
    ``protocol`` or ``maths`` adds the nodes' own header coding, then their maths (those of
    ``scenario``).
    """
    from stl_pi2_ros.graph.shards import split_rows

    me = [sys.executable, str(Path(__file__).resolve())]
    procs, sims = [], []
    start_at = time.time() + 3.0 + 0.5 * shards * robots
    try:
        for k, (lo, hi) in enumerate(split_rows(batch, shards)):
            common = ["--robots", str(robots), "--batch", str(hi - lo), "--floor-steps",
                      str(steps), "--prefix", f"/floor{k}", "--executor", executor,
                      "--start-at", str(start_at), "--floor-with", floor_with,
                      "--scenario", scenario]
            procs += [subprocess.Popen(
                me + ["--role", "floor-controller", "--index", str(r)] + common,
                env=_env(domain, keystore, _enclave(f"/floor{k}/floor_controller{r}")),
                stdout=subprocess.DEVNULL) for r in range(robots)]
            sims.append(subprocess.Popen(
                me + ["--role", "floor-sim"] + common,
                env=_env(domain, keystore, _enclave(f"/floor{k}/floor_simulator")),
                stdout=subprocess.PIPE, text=True))
        outs = [json.loads(p.communicate(timeout=600)[0].strip().splitlines()[-1])
                for p in sims]
    finally:
        _stop(procs + sims)
    return max(outs, key=lambda o: o["step_ms"])


#: what the floor's nodes do besides exchanging the lockstep messages (--floor-stages)
FLOOR_STAGES = ("bare", "protocol", "maths")


def print_floor_stages(robots, batch, steps, domain, executor, shards, repeat,
                       scenario) -> None:
    """The floor bare, with the nodes' protocol coding, and with their maths too: each
    repeat measures the three in turn, so a drift of the machine's speed hits all alike.
    """
    runs = {stage: [] for stage in FLOOR_STAGES}
    for _ in range(repeat):
        for stage in FLOOR_STAGES:
            runs[stage].append(measure_floor(robots, batch, steps, domain, executor, shards,
                                             stage, scenario)["step_ms"])
    bare = statistics.median(runs["bare"])
    print(f"| floor S={shards} executor={executor} | ms/step (median of {repeat}) | "
          f"min, max | / bare |")
    print("| --- | --- | --- | --- |")
    for stage, label in zip(FLOOR_STAGES, ("bare messages", "+ the nodes' header coding",
                                           "+ their maths (integrate, PPC commands)")):
        v = sorted(runs[stage])
        med = statistics.median(v)
        print(f"| {label} | {med:.3f} | {v[0]:.3f}, {v[-1]:.3f} | {med / bare:.2f} |")


def measure_graph(scenario: str, iterations: int, samples: int, seed: int, out_dir: Path,
                  domain: int, extra: dict | None = None, *, shards: int = 1,
                  executor: str = "events", learning: str = "central", keystore=None) -> dict:
    """A whole training through the graph: one process per node, as ``ros2 launch`` runs it
    (with ``keystore``: as ``security:=true`` runs it, each node in its own enclave).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from stl_pi2_ros import load_scenario
    from stl_pi2_ros.nodes.common import EVENTS_QOS, resolve_scenario
    from stl_pi2_ros.graph.protocol import TOPIC_STATUS
    from stl_pi2_ros.graph.shards import shard_prefix

    path = str(resolve_scenario(scenario))
    robots = load_scenario(path).robots
    extra = extra or {}

    def more(role):
        return [a for kv in extra.get(role, []) for a in ("-p", kv)]

    py = [sys.executable, "-m"]
    ex = ["-p", f"executor:={executor}"]
    cmds = []
    for k in range(shards):
        P = shard_prefix(k, shards)
        cmds.append(py + ["stl_pi2_ros.nodes.simulator", "--ros-args", "-r",
                          f"__ns:={P or '/'}", "-p", f"scenario:={path}", "-p",
                          "step_timeout:=30.0", "-p", f"publish_clock:={str(k == 0).lower()}"]
                    + ex + more("simulator"))
        cmds += [py + ["stl_pi2_ros.nodes.controller", "--ros-args", "-r", f"__ns:={P}/{r}",
                       "-r", "__node:=controller", "-p", f"scenario:={path}",
                       "-p", "use_sim_time:=true"] + ex + more("controller") for r in robots]
    learner_cmd = py + ["stl_pi2_ros.nodes.learner", "--ros-args", "-p", f"scenario:={path}",
                        "-p", "use_sim_time:=true", "-p", f"iterations:={iterations}",
                        "-p", f"samples:={samples}", "-p", f"seed:={seed}",
                        "-p", f"out_dir:={out_dir}", "-p", "batch_timeout:=600.0",
                        "-p", f"shards:={shards}", "-p", f"learning:={learning}",
                        "-p", "startup_timeout:=120.0"] + ex + more("learner")

    ctx = rclpy.context.Context()
    saved = dict(os.environ)
    if keystore is not None:              # this process reads the status as the observer
        os.environ.update(_env(domain, keystore, _enclave("/observer")))
    try:
        rclpy.init(context=ctx, domain_id=domain)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    node = rclpy.create_node("bench_observer", context=ctx)
    events = []
    for k in range(shards):
        node.create_subscription(String, shard_prefix(k, shards) + TOPIC_STATUS,
                                 lambda m, k=k: events.append(
                                     (time.perf_counter(), k, json.loads(m.data))), EVENTS_QOS)
    spinner = SingleThreadedExecutor(context=ctx)
    spinner.add_node(node)
    t_launch = time.perf_counter()

    def env_of(cmd):                      # the node's fully qualified name: its enclave
        module = cmd[2].rsplit(".", 1)[1]
        ns = next((a[len("__ns:="):] for a in cmd if a.startswith("__ns:=")), "/")
        return _env(domain, keystore, _enclave(f"{ns.rstrip('/')}/{module}")
                    if keystore is not None else None)

    procs = [subprocess.Popen(c, env=env_of(c), stderr=subprocess.DEVNULL) for c in cmds]
    learner = subprocess.Popen(learner_cmd, env=env_of(learner_cmd), stderr=subprocess.PIPE,
                               text=True)
    procs.append(learner)
    try:
        while learner.poll() is None:
            spinner.spin_once(timeout_sec=0.1)
        t_end = time.perf_counter()
        for _ in range(10):                       # the last events
            spinner.spin_once(timeout_sec=0.05)
    finally:
        _stop(procs)
        spinner.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
    err = learner.stderr.read()
    if learner.returncode != 0:
        raise RuntimeError(f"the learner exited with {learner.returncode}:\n{err[-3000:]}")
    started = [t for t, _, e in events if e["event"] == "batch_started"]
    finished = [e for _, _, e in events if e["event"] == "batch_finished"]
    # between batches: from shard 0's batch_finished to its next batch_started (the learner
    # receives the trajectory, scores, records, samples, sends the next batch)
    t_fin = [t for t, k, e in events if e["event"] == "batch_finished" and k == 0]
    t_sta = [t for t, k, e in events if e["event"] == "batch_started" and k == 0]
    gaps = [s - f for f, s in zip(t_fin, t_sta[1:])]
    summary = json.loads((out_dir / "summary.json").read_text())
    by_batch: dict = {}
    for e in finished:                             # a batch's step time: its slowest shard's
        if e["batch"] <= iterations:
            by_batch[e["batch"]] = max(by_batch.get(e["batch"], 0.0), e["step_ms"])
    train = list(by_batch.values())
    return {"robots": len(robots), "batches": len({e["batch"] for e in finished}),
            "T": finished[0]["T"], "step_ms_median": statistics.median(train),
            "step_ms_min": min(train), "step_ms_max": max(train),
            "training_s": t_end - started[0], "startup_s": started[0] - t_launch,
            "gap_s_median": statistics.median(gaps) if gaps else 0.0,
            "gap_s_max": max(gaps) if gaps else 0.0,
            "status": summary["status"], "episodes": len(summary["episodes"]),
            "learning": summary.get("learning"), "shards": summary.get("shards"),
            "final_cost": summary["final"]["cost"],
            "final_robustness": summary["final"]["robustness"]}


def print_bandwidth(R: int, T: int, N: int) -> None:
    """The traffic of both modes, from the protocol's own messages (``graph.bandwidth``)."""
    from stl_pi2_ros.graph.bandwidth import report
    print(report(N=N, T=T, R=R))


def _load() -> str:
    try:
        one, five, _ = os.getloadavg()
        return f"load average {one:.2f} (1 min), {five:.2f} (5 min)"
    except OSError:
        return "load average unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="consensus.yaml")
    ap.add_argument("--iterations", "-K", type=int, default=50)
    ap.add_argument("--samples", "-N", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shards", "-S", default="1,2",
                    help="comma-separated shard counts to measure (default 1,2)")
    ap.add_argument("--executor", default="single,events",
                    help="comma-separated executors to measure: single, events")
    ap.add_argument("--learning", default="central",
                    help="comma-separated learning modes to measure: central, robots")
    ap.add_argument("--security", default="off",
                    help="comma-separated: off, on (every process in its own SROS2 enclave, "
                         "Enforce; needs sros2)")
    ap.add_argument("--floor-steps", type=int, default=2000)
    ap.add_argument("--floor-repeat", type=int, default=3,
                    help="floor measurements per configuration (the median is the floor)")
    ap.add_argument("--domain", type=int, default=None,
                    help="ROS_DOMAIN_ID of the runs (default: a random one in 150..229)")
    ap.add_argument("--out", default=None, help="run directory (default: a temporary one)")
    ap.add_argument("--skip-graph", action="store_true", help="only the floor")
    ap.add_argument("--floor-stages", action="store_true",
                    help="only the floor, three ways, alternating: bare, with the nodes' "
                         "protocol coding, and with their maths too (where a step goes)")
    ap.add_argument("--floor-with", default="bare", choices=FLOOR_STAGES,
                    help=argparse.SUPPRESS)
    ap.add_argument("--bandwidth", action="store_true",
                    help="only print the bytes per batch of each topic (needs no ROS)")
    for role in ("simulator", "controller", "learner"):
        ap.add_argument(f"--{role}-param", action="append", default=[], metavar="NAME:=VALUE",
                        help=f"extra parameter of the {role} node(s), e.g. "
                             f"{'display_every:=0' if role != 'learner' else 'record_every:=-1'}")
    ap.add_argument("--role", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--robots", type=int, default=3, help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=101, help=argparse.SUPPRESS)
    ap.add_argument("--prefix", default="", help=argparse.SUPPRESS)
    ap.add_argument("--start-at", type=float, default=0.0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.bandwidth:
        from stl_pi2_ros import load_scenario
        path = Path(args.scenario)
        s = load_scenario(path if path.is_file() else ROOT / "config" / args.scenario)
        print_bandwidth(s.R, s.T, args.samples)
        return 0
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

    try:
        from rclpy.experimental import EventsExecutor  # noqa: F401
        has_events = True
    except ImportError:
        has_events = False
    s = load_scenario(resolve_scenario(args.scenario))
    domain = args.domain if args.domain is not None else random.randrange(150, 230)
    B = args.samples + 1
    shard_counts = [int(v) for v in args.shards.split(",")]
    executors = args.executor.split(",")
    learnings = args.learning.split(",")
    print(f"scenario {s.name}: {s.R} robots, T = {s.T} steps, B = {B} rollouts "
          f"(K = {args.iterations}, N = {args.samples}); {os.cpu_count()} CPUs, {_load()}; "
          f"RMW {os.environ.get('RMW_IMPLEMENTATION', 'default')}; one process per node; "
          f"EventsExecutor {'present' if has_events else 'absent: events falls back to single'}")
    if args.floor_stages:
        print_floor_stages(s.R, B, args.floor_steps, domain, executors[0], shard_counts[0],
                           max(1, args.floor_repeat), args.scenario)
        return 0
    securities = args.security.split(",")
    if set(securities) - {"off", "on"}:
        ap.error(f"--security {args.security}: expected off, on or off,on")
    keystores = {}
    work = tempfile.TemporaryDirectory(prefix="bench_graph_keystore_")
    if "on" in securities:
        for S in shard_counts:
            keystores[S] = make_bench_keystore(Path(work.name) / f"S{S}", s.robots, S, domain)
    rows = []
    for S, ex, sec in ((S, ex, sec) for S in shard_counts for ex in executors
                       for sec in securities):
        ks = keystores.get(S) if sec == "on" else None
        runs = sorted(measure_floor(s.R, B, args.floor_steps, domain, ex, S,
                                    keystore=ks)["step_ms"]
                      for _ in range(max(1, args.floor_repeat)))
        floor = statistics.median(runs)
        print(f"floor S={S} executor={ex} security={sec}: {floor:.3f} ms per step (median "
              f"of {len(runs)} runs of {args.floor_steps} steps, min {runs[0]:.3f}, max "
              f"{runs[-1]:.3f}); {_load()}", flush=True)
        for learning in learnings:
            row = {"S": S, "executor": ex, "learning": learning, "floor": floor,
                   "security": sec}
            if not args.skip_graph:
                with tempfile.TemporaryDirectory() as tmp:
                    out = Path(args.out) / f"S{S}-{ex}-{learning}-{sec}" if args.out \
                        else Path(tmp) / "run"
                    g = measure_graph(args.scenario, args.iterations, args.samples,
                                      args.seed, out, domain,
                                      {"simulator": args.simulator_param,
                                       "controller": args.controller_param,
                                       "learner": args.learner_param},
                                      shards=S, executor=ex, learning=learning,
                                      keystore=ks)
                row.update(g)
                print(f"graph S={S} executor={ex} learning={learning} security={sec}: "
                      f"{g['step_ms_median']:.3f} ms per step (median; min "
                      f"{g['step_ms_min']:.3f}, max {g['step_ms_max']:.3f}), training "
                      f"{g['training_s']:.1f} s, {g['status']}, cost {g['final_cost']:.4f},"
                      f" robustness {g['final_robustness']:.4f}; between batches "
                      f"{g['gap_s_median']:.2f} s (median; max {g['gap_s_max']:.2f}); "
                      f"{_load()}", flush=True)
            rows.append(row)
    print()
    print(f"| S | executor | learning | security | floor ms/step | graph ms/step | graph / "
          f"floor | between batches s | training s (K = {args.iterations}, N = "
          f"{args.samples}) | final C, rho |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        if "step_ms_median" in r:
            print(f"| {r['S']} | {r['executor']} | {r['learning']} | {r['security']} | "
                  f"{r['floor']:.3f} | "
                  f"{r['step_ms_median']:.3f} | {r['step_ms_median'] / r['floor']:.2f} | "
                  f"{r['gap_s_median']:.2f} | {r['training_s']:.1f} | {r['final_cost']:.4f}, "
                  f"{r['final_robustness']:.4f} |")
        else:
            print(f"| {r['S']} | {r['executor']} | {r['learning']} | {r['security']} | "
                  f"{r['floor']:.3f} | | | | | |")
    print(f"\n{_load()} at the end")
    work.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())

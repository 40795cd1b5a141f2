"""The training graph under fuzz: bad messages into every topic its nodes subscribe to, during
a training, and the training still ends with the bits of one process.

The graph runs as users run it, every node in its own process (simulator, three controllers,
learner); this test process is the fuzzer: it listens to every topic (to replay what it heard)
and, every few milliseconds until the learner exits, publishes one bad message into one of them:

* ``garbage``: random numbers, random ``data_offset`` and ``dim``;
* ``nan_header``: a message heard on the topic with one to three header slots set to NaN or
  +-inf;
* ``wrong_kind``: a message heard on another topic (another header kind, or another robot's);
* ``huge_claim``: a header of the topic's kind whose ``dim`` claims 2^31 - 1 rows;
* ``huge``: a million numbers (8 MB);
* ``bad_payload``: a message heard on the topic with one number more or fewer;
* ``replay``: a message heard on the topic earlier, as it was;
* on the JSON topics: invalid JSON, JSON that is not an object, objects with fields of the
  wrong types, a 1 MB string, and replays.

What is not sent: a forgery (a well-formed message of the live run, batch and step with other
numbers, finite integers in its header included: another fingerprint, a batch far ahead): nothing
but authentication tells it from the real one (SROS2, docs/faults.md). The services (``run_batch``,
``reset``) take no payload and are not fuzzed.

Needs rclpy and the package importable; about a minute per learning mode on 2 cores:
``slow`` (``python -m pytest -m slow test/test_fuzz_graph.py``). Bounded: the learner gives up
by itself (``startup_timeout``, ``batch_timeout``) and every process is killed at the end.
"""

from __future__ import annotations

import array
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, deque

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String  # noqa: E402

import stl_pi2_ros  # noqa: E402
from stl_pi2_ros.graph import protocol as pr  # noqa: E402
from stl_pi2_ros.nodes.common import (  # noqa: E402
    EVENTS_QOS, LATCHED_QOS, LOCKSTEP_QOS, TRAJECTORY_QOS)

pytestmark = pytest.mark.slow

ROBOTS = ("robot1", "robot2", "robot3")


def training_topics(learning: str) -> list[tuple[str, type, object]]:
    """Every topic a node of the training graph subscribes to (``nodes/*.py``), with its type
    and QoS: the simulator's, the controllers' and the learner's.
    """
    t = [(pr.TOPIC_BATCH, Float64MultiArray, LATCHED_QOS),          # simulator
         (pr.TOPIC_RUN, String, LATCHED_QOS),                       # simulator, controllers
         (pr.TOPIC_STATE, Float64MultiArray, LOCKSTEP_QOS),         # controllers
         (pr.TOPIC_UPDATE, Float64MultiArray, LATCHED_QOS),         # controllers (robots)
         (pr.TOPIC_TRAJECTORY, Float64MultiArray, TRAJECTORY_QOS),  # learner
         (pr.TOPIC_STATUS, String, EVENTS_QOS)]                     # learner
    for r in ROBOTS:
        t += [(pr.robot_topic(r, "command"), Float64MultiArray, LOCKSTEP_QOS),     # simulator
              (pr.robot_topic(r, "feedforward"), Float64MultiArray, LATCHED_QOS),  # controller
              (pr.robot_topic(r, "block"), Float64MultiArray, LATCHED_QOS),        # learner
              (pr.robot_topic(r, "restore"), Float64MultiArray, LATCHED_QOS),      # controller
              (pr.robot_topic(r, "status"), String, EVENTS_QOS)]                   # learner
    return t


def _array(data, offset, dims) -> Float64MultiArray:
    m = Float64MultiArray()
    m.layout.data_offset = int(offset)
    m.layout.dim = [MultiArrayDimension(label=lab, size=int(size), stride=int(stride))
                    for lab, size, stride in dims]
    m.data = array.array("d", np.asarray(data, dtype=np.float64).ravel().tobytes())
    return m


def _copy(m: Float64MultiArray, data=None) -> Float64MultiArray:
    return _array(np.frombuffer(m.data, dtype=np.float64) if data is None else data,
                  m.layout.data_offset, [(d.label, d.size, d.stride) for d in m.layout.dim])


class Fuzzer:
    """A node that hears every topic and publishes one bad message per tick into one."""

    def __init__(self, node, topics, rng: random.Random):
        self.node, self.rng = node, rng
        self.topics = topics
        self.heard: dict[str, deque] = {}
        self.pubs = {}
        self.sent = Counter()
        self.events = []
        for name, typ, qos in topics:
            self.heard[name] = deque(maxlen=3 if "trajectory" in name else 20)
            self.pubs[name] = node.create_publisher(typ, name, qos)
            node.create_subscription(typ, name, lambda m, n=name: self._hear(n, m), qos)

    def _hear(self, name, msg) -> None:
        self.heard[name].append(msg)
        if name == pr.TOPIC_STATUS:
            try:
                self.events.append(json.loads(msg.data))
            except ValueError:
                pass

    def heard_elsewhere(self, name):
        others = [n for n, q in self.heard.items() if n != name and q
                  and self.pubs[n].msg_type is self.pubs[name].msg_type]
        return self.rng.choice(self.heard[self.rng.choice(others)]) if others else None

    def bad_array(self, name) -> tuple[str, Float64MultiArray]:
        rng = self.rng
        heard = list(self.heard[name])
        kind = rng.choice(["garbage", "nan_header", "wrong_kind", "huge_claim", "bad_payload",
                           "replay", "replay", "garbage"] + (["huge"] if rng.random() < 0.1
                                                             else []))
        if kind in ("nan_header", "bad_payload", "replay") and not heard:
            kind = "garbage"
        if kind == "wrong_kind":
            other = self.heard_elsewhere(name)
            if other is not None:
                return kind, other
            kind = "garbage"
        if kind == "garbage":
            n = rng.randrange(0, 64)
            data = [rng.choice([rng.uniform(-1e3, 1e3), math.nan, math.inf, -math.inf, 0.0,
                                float(rng.randrange(0, 9))]) for _ in range(n)]
            dims = [(rng.choice(["rollout", "step", "x", ""]), rng.randrange(0, 100),
                     rng.randrange(0, 1000)) for _ in range(rng.randrange(0, 4))]
            return kind, _array(data, rng.randrange(0, 70), dims)
        if kind == "huge":
            return kind, _array(np.full(1_000_000, 1.0), 0, [("rollout", 1_000_000, 1_000_000)])
        if kind == "huge_claim":
            src = rng.choice(heard) if heard else None
            head = (np.frombuffer(src.data, dtype=np.float64)[:src.layout.data_offset]
                    if src is not None else np.ones(9))
            return kind, _array(head, len(head), [("rollout", 2 ** 31 - 1, 2 ** 31 - 1),
                                                  ("step", 2 ** 31 - 1, 1)])
        src = rng.choice(heard)
        data = np.frombuffer(src.data, dtype=np.float64).copy()
        if kind == "nan_header":
            off = min(src.layout.data_offset, data.size)
            for i in rng.sample(range(off), k=min(off, rng.randrange(1, 4))):
                data[i] = rng.choice([math.nan, math.inf, -math.inf])
            return kind, _copy(src, data)
        if kind == "bad_payload":
            data = data[:-1] if data.size and rng.random() < 0.5 else np.append(data, 0.0)
            return kind, _copy(src, data)
        return kind, src                                        # replay

    def bad_string(self, name) -> tuple[str, String]:
        rng = self.rng
        heard = list(self.heard[name])
        kind = rng.choice(["bad_json", "not_object", "wrong_types", "replay", "replay"]
                          + (["huge"] if rng.random() < 0.1 else []))
        if kind == "replay" and not heard:
            kind = "bad_json"
        if kind == "replay":
            return kind, rng.choice(heard)
        text = {"bad_json": rng.choice(["{", "}{", "\x00\xff", "", "{'event': 1}", "nan"]),
                "not_object": rng.choice(["[1, 2]", "null", "3", "\"done\"", "true"]),
                "wrong_types": json.dumps(rng.choice([
                    {"event": 5, "run": "x"}, {"event": "refused", "run": None},
                    {"event": "timeout", "run": [1], "batch": {}, "attempt": -1},
                    {"run": 1e308, "scenario": 7, "fingerprint": "f"}])),
                "huge": "x" * 1_000_000}[kind]
        return kind, String(data=text)

    def tick(self) -> None:
        name, typ, _ = self.rng.choice(self.topics)
        kind, msg = (self.bad_array(name) if typ is Float64MultiArray
                     else self.bad_string(name))
        self.pubs[name].publish(msg)
        self.sent[(name, kind)] += 1


def graph_subscriptions(node) -> set[str]:
    """The topics the graph's nodes subscribe to, from the ROS graph itself."""
    out = set()
    for name, ns in node.get_node_names_and_namespaces():
        if name not in ("simulator", "learner", "controller"):
            continue
        try:
            subs = node.get_subscriber_names_and_types_by_node(name, ns)
        except Exception:  # noqa: BLE001 - a node not (yet) known to the graph
            continue
        out |= {topic for topic, _ in subs}
    return out


def _env(domain: int):
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _node(module, *ros_args):
    return [sys.executable, "-m", f"stl_pi2_ros.nodes.{module}", "--ros-args", *ros_args]


def without(entry: dict, *keys) -> dict:
    return {k: v for k, v in entry.items() if k not in keys}


@pytest.mark.parametrize("learning", ["central", "robots"])
def test_bad_messages_do_not_move_the_training(config_dir, tmp_path, learning):
    from ros_domain import domain_id

    scenario = config_dir / "consensus.yaml"
    K, N = 3, 8
    domain = domain_id()
    env = _env(domain)
    sc = ["-p", f"scenario:={scenario}"]
    run = tmp_path / "run"
    procs = {"simulator": subprocess.Popen(_node("simulator", *sc), env=env,
                                           stderr=subprocess.DEVNULL)}
    for r in ROBOTS:
        procs[r] = subprocess.Popen(_node("controller", "-r", f"__ns:=/{r}", *sc), env=env,
                                    stderr=subprocess.DEVNULL)

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("fuzzer", context=ctx)
    seed = int.from_bytes(os.urandom(4), "little")
    fuzz = Fuzzer(node, training_topics(learning), random.Random(seed))
    progress = []
    node.create_subscription(String, pr.TOPIC_PROGRESS,
                             lambda m: progress.append(json.loads(m.data)), EVENTS_QOS)
    stop = threading.Event()
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    node.create_timer(0.004, fuzz.tick)          # in the executor's thread, as the hearing

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    learner = subprocess.Popen(
        _node("learner", *sc, "-p", f"iterations:={K}", "-p", f"samples:={N}", "-p",
              f"out_dir:={run}", "-p", f"learning:={learning}", "-p", "record_every:=1",
              "-p", "startup_timeout:=90.0", "-p", "batch_timeout:=120.0"),
        env=env, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    subscribed, next_look = None, 0.0
    try:
        while learner.poll() is None and time.monotonic() - t0 < 400:
            if fuzz.heard[pr.TOPIC_TRAJECTORY] and time.monotonic() > next_look:
                # the graph is up: what it hears (accumulated: discovery is gradual)
                subscribed = (subscribed or set()) | graph_subscriptions(node)
                next_look = time.monotonic() + 1.0
            time.sleep(0.05)
        stop.set()
        rc = learner.wait(timeout=30)
        err = learner.stderr.read()
    finally:
        stop.set()
        spinner.join(5)
        for p in [*procs.values(), learner]:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in [*procs.values(), learner]:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        node.destroy_node()
        ctx.try_shutdown()
    sent = sum(fuzz.sent.values())
    by_kind = Counter()
    for (_, kind), c in fuzz.sent.items():
        by_kind[kind] += c
    topics_hit = {name for name, _ in fuzz.sent}
    print(f"{learning}: {sent} bad messages in {time.monotonic() - t0:.1f} s (fuzz seed {seed}) "
          f"into {len(topics_hit)} topics: {dict(by_kind)}")
    drops = [e.get("dropped") for e in fuzz.events if isinstance(e, dict) and "dropped" in e]
    print(f"simulator drop counters per batch: {drops}")
    print(f"learner: ignored {progress[-1].get('ignored') if progress else '?'} messages, "
          f"tries per batch {[p.get('tries') for p in progress]}")
    assert rc == 0, f"fuzz seed {seed}: " + err[-3000:]
    assert topics_hit == {name for name, _, _ in training_topics(learning)}
    reference = stl_pi2_ros.train(
        stl_pi2_ros.load_scenario(scenario), seed=0, iterations=K, samples=N,
        **({"cov_structure": "per_robot"} if learning == "robots" else {}))
    got = np.load(run / "theta.npz")
    np.testing.assert_array_equal(got["theta_next"], reference.theta,
                                  err_msg=f"fuzz seed {seed}")
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "finished"
    assert ([without(e, "wall_s") for e in summary["history"]]
            == [without(e, "wall_s") for e in reference.history]), f"fuzz seed {seed}"
    # every topic a node of the graph subscribes to was fuzzed (/parameter_events: rclpy's)
    print(f"the graph subscribes to {sorted(subscribed or ())}")
    assert subscribed, "the graph's subscriptions were not read"
    assert subscribed - {"/parameter_events"} <= topics_hit, subscribed - topics_hit

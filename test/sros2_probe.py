"""A stranger (or an observer) beside a graph: what it hears, and whether its messages reach.

    python test/sros2_probe.py --out FILE.json --duration S [--listen TOPIC=TYPE ...]
                               [--publish TOPIC=TYPE ...] [--stop-file PATH] [--graph]
                               [--name NODE] [--ros-args ...]

It runs with whatever SROS2 settings its environment and ``--ros-args`` give it (none: a node
without an enclave; another keystore; the graph's ``/stl_pi2/observer``). For ``--duration``
seconds (or until ``--stop-file`` exists) it subscribes to every ``--listen`` topic and
publishes a message on every ``--publish`` topic every 20 ms: garbage on the lockstep topics
(``Float64MultiArray`` of the state's and command's kinds), a fast ``TwistStamped`` on a
``cmd_vel``, each marked (``MARK``) so that it does not count what it hears of its own. It
writes, as JSON, every second and when it ends (SIGTERM and SIGINT end it): the messages heard
per topic (and the last one of each ``String`` topic), the most subscribers any of its
publishers matched, the most publishers any of its subscriptions matched, which publishers or
subscriptions could not even be created (SROS2 permissions refuse them at creation), and with
``--graph`` every node's topics and services as discovery shows them. Used by
test/test_sros2.py and test/test_netns.py.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time


#: The value that marks a forgery.
MARK = 123456.0


def _types():
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from std_msgs.msg import Float64MultiArray, Header, String
    return {"Float64MultiArray": Float64MultiArray, "String": String,
            "TwistStamped": TwistStamped, "Header": Header, "PoseStamped": PoseStamped}


def _forgery(kind, topic: str, k: int):
    msg = kind()
    name = type(msg).__name__
    if name == "Float64MultiArray":
        # a State (kind 4) or Command (kind 5) header with made-up numbers and a payload
        msg.layout.data_offset = 6
        msg.data = [4.0 if topic.endswith("state") else 5.0, 1.0, 1.0, 1.0, float(k), 0.0] \
            + [99.0] * 5 + [MARK]
    elif name == "TwistStamped":
        msg.header.frame_id = "world"
        msg.twist.linear.x = 5.0
        msg.twist.linear.y = -5.0
        msg.twist.angular.z = MARK
    elif name == "String":
        msg.data = json.dumps({"event": "forged", "k": k, "mark": MARK})
    elif name == "Header":
        msg.frame_id = f"forged {MARK}"
    elif name == "PoseStamped":
        msg.header.frame_id = "world"
        msg.pose.position.x = MARK
    return msg


def forged(msg) -> bool:
    """Tell a message this probe sent (it also hears its own on a topic it listens to)."""
    name = type(msg).__name__
    if name == "Float64MultiArray":
        return len(msg.data) > 0 and msg.data[-1] == MARK
    if name == "TwistStamped":
        return msg.twist.angular.z == MARK
    if name == "String":
        return str(MARK) in msg.data
    if name == "PoseStamped":
        return msg.pose.position.x == MARK
    return msg.frame_id == f"forged {MARK}"


def main(argv=None) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--publish", action="append", default=[])
    ap.add_argument("--stop-file", default=None)
    ap.add_argument("--name", default="probe")
    ap.add_argument("--graph", action="store_true",
                    help="record every node's topics and services (as discovery shows them)")
    args, ros_args = ap.parse_known_args(argv)
    types = _types()
    # SIGTERM or SIGINT (tools/netns_graph.sh stops its intruder so) ends the probe with its
    # report written, like --duration
    from rclpy.signals import SignalHandlerOptions
    stopping = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stopping.append(True))
    rclpy.init(args=[sys.argv[0], *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(args.name)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    heard: dict[str, int] = {}
    last: dict[str, str] = {}
    refused: list[str] = []
    subs, pubs = {}, {}

    def on(topic, msg):
        if forged(msg):
            return
        heard[topic] = heard.get(topic, 0) + 1
        if hasattr(msg, "data") and isinstance(msg.data, str):
            last[topic] = msg.data

    for item in args.listen:
        topic, _, kind = item.partition("=")
        heard[topic] = 0
        for q in (qos, latched):        # a latched topic answers a transient-local reader
            try:
                subs.setdefault(topic, []).append(node.create_subscription(
                    types[kind], topic, lambda m, t=topic: on(t, m), q))
            except Exception as e:          # noqa: BLE001 (rclpy raises its own kinds)
                refused.append(f"subscribe {topic}: {type(e).__name__}")
                break
    for item in args.publish:
        topic, _, kind = item.partition("=")
        try:
            pubs[topic] = (node.create_publisher(types[kind], topic, qos), types[kind])
        except Exception as e:              # noqa: BLE001
            refused.append(f"publish {topic}: {type(e).__name__}")
    matched_subscribers = {t: 0 for t in pubs}
    matched_publishers = {t: 0 for t in subs}
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + args.duration
    k = 0
    sent = 0
    next_send = time.monotonic()
    graph: dict[str, dict[str, set]] = {}
    next_look = time.monotonic()

    def look():
        own = node.get_fully_qualified_name()
        for name, ns in node.get_node_names_and_namespaces():
            fqn = f"{ns.rstrip('/')}/{name}"
            if fqn == own:
                continue
            g = graph.setdefault(fqn, {k: set() for k in ("publish", "subscribe", "serve",
                                                          "call")})
            for key, get in (("publish", node.get_publisher_names_and_types_by_node),
                             ("subscribe", node.get_subscriber_names_and_types_by_node),
                             ("serve", node.get_service_names_and_types_by_node),
                             ("call", node.get_client_names_and_types_by_node)):
                try:
                    g[key].update(t for t, _ in get(name, ns))
                except Exception:               # noqa: BLE001 (the node has just gone)
                    pass

    def report():
        result = {"heard": heard, "last": last, "refused": refused, "sent": sent,
                  "matched_subscribers": matched_subscribers,
                  "matched_publishers": matched_publishers,
                  "graph": {n: {k: sorted(v) for k, v in g.items()} for n, g in graph.items()}}
        tmp = args.out + ".tmp"
        with open(tmp, "w") as f:
            json.dump(result, f)
        os.replace(tmp, args.out)

    next_report = time.monotonic() + 1.0
    while time.monotonic() < end:
        if time.monotonic() >= next_report:        # also while running: a test may poll it
            next_report += 1.0
            report()
        if args.graph and time.monotonic() >= next_look:
            next_look += 1.0
            look()
        if stopping or (args.stop_file and os.path.exists(args.stop_file)):
            break
        executor.spin_once(timeout_sec=0.005)
        if time.monotonic() >= next_send:
            next_send += 0.02
            k += 1
            for topic, (pub, kind) in pubs.items():
                pub.publish(_forgery(kind, topic, k))
                sent += 1
                own = int(topic in subs)        # its own volatile reader (the latched one
                matched_subscribers[topic] = max(matched_subscribers[topic],
                                                 pub.get_subscription_count() - own)
            for topic, ss in subs.items():              # does not match a volatile writer)
                own = [int(topic in pubs and i == 0) for i in range(len(ss))]
                matched_publishers[topic] = max([matched_publishers[topic]] + [
                    s.get_publisher_count() - o for s, o in zip(ss, own)])
    report()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

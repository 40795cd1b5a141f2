"""Which node of the graphs uses which topic and service, in which direction: SROS2 grants.

Every node of ``consensus.launch.py`` (simulator, controllers, learner) and of
``deploy.launch.py`` (monitor, deploy controllers, plant) runs with ``security:=true`` in an
SROS2 enclave of its own, ``ENCLAVE_ROOT`` + its fully qualified node name
(``/stl_pi2/robot1/controller``), whose permissions allow it the names below and nothing
else. The names are built from the constants the nodes use (``graph/protocol.py``,
``deploy/names.py``), resolved as the nodes resolve them under the launch files' namespaces
and remaps, so a renamed topic moves its permission with it.

A grant covers what its node may use under **any** option of its launch file, for the given
robots and shards: both learning modes (a controller may publish its ``block`` and read a
``feedforward``), both pose types, delayed poses, lockstep acknowledgements and ``/clock``.
What ROS itself needs of every node is added: ``/rosout``, ``/parameter_events``, the parameter
and type-description services (``HIDDEN_SERVICES``), and the lifecycle services and
``~/transition_event`` of the (managed) deploy controllers. ``ros_discovery_info`` is added by
sros2 for Cyclone DDS.

The ``observer`` enclave is for a user's tools (``ros2 topic echo`` with
``ROS_SECURITY_ENCLAVE_OVERRIDE=/stl_pi2/observer``, a test's listener): it may read every
topic the graph's nodes publish and publish nothing but what ROS needs of any node. The
``operator`` enclave is for ``ros2 param`` and ``ros2 lifecycle``: it may call every node's
parameter services, the deploy controllers' lifecycle services and ``/monitor/start``, and read
or publish no topic of the graph.

An enclave belongs to a process (an rclpy context), not to a node: with
``robots_per_process:=R > 1`` the controllers of R robots share a process, hence one enclave,
``process_enclave`` (``/stl_pi2/controllers/robot1/robot2``), whose policy holds the profiles
of its robots' nodes, each the grant of one controller per process: sros2 makes the enclave's
permissions their union (``process_grants``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..deploy import names as deploy_names
from ..graph import protocol as P
from ..graph.shards import robot_groups, shard_prefix

#: The enclaves' common root: the enclave of node ``/a/b`` is ``/stl_pi2/a/b``.
ENCLAVE_ROOT = "/stl_pi2"
#: The enclave of the read-only observer (a user's ``ros2 topic echo``, a test's listener).
OBSERVER = "observer"
#: The enclave of a user's ``ros2 param`` and ``ros2 lifecycle`` (parameter and lifecycle calls).
OPERATOR = "operator"
#: Node names of consensus.launch.py (a controller in ``P/<robot>``).
CONTROLLER = "controller"
#: The executables that run several robots' controllers in one process (robots_per_process).
CONTROLLERS_PROCESS = "controllers"
DEPLOY_CONTROLLERS_PROCESS = "deploy_controllers"
#: Topics every rclpy node publishes.
HIDDEN_TOPICS = ("/rosout", "/parameter_events")
#: Services every rclpy node serves (``~/<name>``): parameters and the type description.
PARAMETER_SERVICES = ("describe_parameters", "get_parameter_types", "get_parameters",
                      "list_parameters", "set_parameters", "set_parameters_atomically")
HIDDEN_SERVICES = tuple(sorted(PARAMETER_SERVICES + ("get_type_description",)))
#: A managed (lifecycle) node's services and its transition topic (``~/<name>``).
LIFECYCLE_SERVICES = ("change_state", "get_available_states", "get_available_transitions",
                      "get_state", "get_transition_graph")
LIFECYCLE_TOPIC = "transition_event"


@dataclass(frozen=True)
class Grant:
    """What one node (or the observer) may do: fully qualified names, each sorted.

    ``publish`` / ``subscribe``: topics; ``serve``: services it answers (reply); ``call``:
    services it calls (request). ``node`` is the fully qualified node name (``/robot1/
    controller``); the enclave is ``ENCLAVE_ROOT + node``, or ``process`` when the node
    shares its process (``process_enclave``) with other robots' nodes.
    """

    node: str
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()
    call: tuple[str, ...] = ()
    process: str = ""

    @property
    def enclave(self) -> str:
        return self.process or enclave_of(self.node)

    @property
    def namespace(self) -> str:
        return self.node.rpartition("/")[0] or "/"

    @property
    def name(self) -> str:
        return self.node.rpartition("/")[2]


def enclave_of(node: str) -> str:
    """Return the enclave of the node with fully qualified name ``node``: ``/stl_pi2<node>``."""
    if not node.startswith("/") or node.endswith("/") or "//" in node:
        raise ValueError(f"node {node!r}: expected a fully qualified node name like /a/b")
    return ENCLAVE_ROOT + node


def node_grant(node: str, *, publish=(), subscribe=(), serve=(), call=(),
               lifecycle=False) -> Grant:
    """Return node ``node``'s grant, with what ROS needs of any node added.

    ``lifecycle``: a managed node (its lifecycle services and transition topic too).
    """
    own = [f"{node}/{s}" for s in HIDDEN_SERVICES]
    topics = list(HIDDEN_TOPICS)
    if lifecycle:
        own += [f"{node}/{s}" for s in LIFECYCLE_SERVICES]
        topics.append(f"{node}/{LIFECYCLE_TOPIC}")
    return Grant(node, publish=tuple(sorted(set(publish) | set(topics))),
                 subscribe=tuple(sorted(set(subscribe))),
                 serve=tuple(sorted(set(serve) | set(own))), call=tuple(sorted(set(call))))


def _full(name: str, prefix: str = "") -> str:
    """``protocol.relative`` as an absolute name: a constant within shard ``prefix``."""
    return "/" + P.relative(name, prefix)


def training_grants(robots, shards: int = 1) -> list[Grant]:
    """Return the grants of the training graph of ``robots`` with ``shards`` simulators.

    As ``consensus.launch.py`` starts it: ``P/simulator`` and ``P/<robot>/controller`` per
    shard ``P`` (``graph.shards.shard_prefix``), one ``/learner``; shard 0's simulator owns
    ``/clock``; controllers and the learner run on sim time.
    """
    robots = _robot_names(robots)
    if not isinstance(shards, int) or shards < 1:
        raise ValueError(f"shards = {shards!r}: expected an integer >= 1")
    out = []
    learner_pub, learner_sub, learner_call = [], [P.TOPIC_CLOCK], []
    for k in range(shards):
        p = shard_prefix(k, shards)
        state, batch, update = _full(P.TOPIC_STATE, p), _full(P.TOPIC_BATCH, p), \
            _full(P.TOPIC_UPDATE, p)
        trajectory, status = _full(P.TOPIC_TRAJECTORY, p), _full(P.TOPIC_STATUS, p)
        services = [_full(P.SERVICE_RUN_BATCH, p), _full(P.SERVICE_RESET, p)]

        def leaf(robot, name):
            return P.robot_topic(robot, name, p)

        sim_pub = [state, trajectory, status]
        sim_pub += [leaf(r, x) for r in robots for x in (P.LEAF_POSE, P.LEAF_PATH)]
        if k == 0:
            sim_pub.append(P.TOPIC_CLOCK)
        out.append(node_grant(
            f"{p}/{P.SIMULATOR}", publish=sim_pub,
            subscribe=[batch, P.TOPIC_RUN] + [leaf(r, P.LEAF_COMMAND) for r in robots],
            serve=services))
        for r in robots:
            out.append(node_grant(
                f"{p}/{r}/{CONTROLLER}",
                publish=[leaf(r, x) for x in (P.LEAF_COMMAND, P.LEAF_BLOCK, P.LEAF_STATUS,
                                              P.LEAF_CMD_VEL)],
                subscribe=[leaf(r, P.LEAF_FEEDFORWARD), leaf(r, P.LEAF_RESTORE), update, state,
                           P.TOPIC_RUN, P.TOPIC_CLOCK]))
        learner_pub += [batch, update] + [leaf(r, x) for r in robots
                                          for x in (P.LEAF_FEEDFORWARD, P.LEAF_RESTORE)]
        learner_sub += [trajectory, status] + [leaf(r, x) for r in robots
                                               for x in (P.LEAF_BLOCK, P.LEAF_STATUS)]
        learner_call += services
    learner_pub += [P.TOPIC_RUN, P.TOPIC_PROGRESS, P.TOPIC_COST, P.TOPIC_ROBUSTNESS, P.TOPIC_LAM]
    out.append(node_grant(f"/{P.LEARNER}", publish=learner_pub, subscribe=learner_sub,
                          call=learner_call))
    return out


def deploy_grants(robots) -> list[Grant]:
    """Return the grants of the deployment graph of ``robots`` (``deploy.launch.py``).

    ``/monitor``, ``/<robot>/deploy_controller`` (managed), ``/plant`` and ``/replanner``
    (``replan:=true``); pose inputs of
    either type and the plant's delayed poses (``latency``); a controller may read every
    robot's poses (the neighbours its policy needs are a subset).
    """
    robots = _robot_names(robots)
    n = deploy_names

    def poses(r):
        return [f"/{r}/{leaf}" for leaf in n.POSE_LEAVES.values()]

    all_poses = [t for r in robots for t in poses(r)]
    delayed = [f"/{r}/{n.DELAYED_LEAF}" for r in robots]
    monitor = f"/{n.MONITOR}"
    out = [node_grant(
        monitor,
        publish=[n.TOPIC_ROBUSTNESS, n.TOPIC_VERDICT, n.TOPIC_START, n.TOPIC_ACK, n.TOPIC_READY],
        subscribe=all_poses + [f"/{r}/{n.INPUT_LEAF}" for r in robots]
        + [f"/{r}/{n.PLAN_STATS_LEAF}" for r in robots] + [n.TOPIC_START, n.TOPIC_CLOCK],
        serve=[n.SERVICE_START])]
    for r in robots:
        out.append(node_grant(
            f"/{r}/{n.DEPLOY_CONTROLLER}",
            publish=[f"/{r}/{leaf}" for leaf in n.CONTROLLER_OUTPUTS] + [n.TOPIC_READY],
            subscribe=all_poses + delayed + [n.TOPIC_START, n.TOPIC_CLOCK, n.TOPIC_PLAN],
            lifecycle=True))
    out.append(node_grant(
        f"/{n.PLANT}",
        publish=all_poses + delayed + [n.TOPIC_START, n.TOPIC_CLOCK],
        subscribe=[f"/{r}/{n.CMD_VEL_LEAF}" for r in robots]
        + [n.TOPIC_READY, n.TOPIC_ACK, n.TOPIC_REPLANNER_ACK]))
    out.append(node_grant(      # replan:=true
        f"/{n.REPLANNER}",
        publish=[n.TOPIC_PLAN, n.TOPIC_READY, n.TOPIC_REPLANNER_ACK],
        subscribe=all_poses + [f"/{r}/{n.INPUT_LEAF}" for r in robots]
        + [n.TOPIC_START, n.TOPIC_CLOCK]))
    return out


def process_enclave(executable: str, robots, prefix: str = "") -> str:
    """Return the enclave of a process that runs several robots' controllers.

    ``/stl_pi2<prefix>/<executable>/<robot>/<robot>...``: ``executable`` is
    ``CONTROLLERS_PROCESS`` (training; ``prefix`` the shard's) or
    ``DEPLOY_CONTROLLERS_PROCESS``; one path component per robot, in the process's order, so
    that two groups never share a name. A group of one robot runs in its node's own enclave.
    """
    robots = _robot_names(robots)
    if len(robots) == 1:
        node = f"{prefix}/{robots[0]}/" + (CONTROLLER if executable == CONTROLLERS_PROCESS
                                           else deploy_names.DEPLOY_CONTROLLER)
        return enclave_of(node)
    return f"{ENCLAVE_ROOT}{prefix}/{executable}/" + "/".join(robots)


def process_grants(robots, per_process: int, shards: int = 1) -> list[Grant]:
    """Return the grants of the shared processes of ``robots_per_process:=per_process``.

    For every group of ``graph.shards.robot_groups(robots, per_process)`` of two robots or
    more: the grants of its robots' controllers (training, in every shard, and deployment),
    each a profile of the group's ``process_enclave`` (``Grant.process``). Empty for
    ``per_process = 1``.
    """
    robots = _robot_names(robots)
    training = {g.node: g for g in training_grants(robots, shards)}
    deploy = {g.node: g for g in deploy_grants(robots)}
    out = []
    for group in robot_groups(robots, per_process):
        if len(group) < 2:
            continue
        for k in range(shards):
            p = shard_prefix(k, shards)
            enclave = process_enclave(CONTROLLERS_PROCESS, group, p)
            out += [replace(training[f"{p}/{r}/{CONTROLLER}"], process=enclave) for r in group]
        enclave = process_enclave(DEPLOY_CONTROLLERS_PROCESS, group)
        out += [replace(deploy[f"/{r}/{deploy_names.DEPLOY_CONTROLLER}"], process=enclave)
                for r in group]
    return out


def observer_grant(grants) -> Grant:
    """Return the read-only observer's grant: it reads every topic ``grants`` publish.

    Its own hidden topics and services are allowed under any node name (``/*/...``): a
    ``ros2`` command names its node at random.
    """
    published = {t for g in grants for t in g.publish}
    return Grant(f"/{OBSERVER}", publish=HIDDEN_TOPICS, subscribe=tuple(sorted(published)),
                 serve=tuple(f"/*/{s}" for s in HIDDEN_SERVICES))


def operator_grant(grants) -> Grant:
    """Return the operator's grant: it may call the services a user drives a graph with.

    Every parameter service (``PARAMETER_SERVICES``) and lifecycle service the nodes of
    ``grants`` serve, and the monitor's ``/monitor/start``; no topic of the graph. Its own
    hidden topics and services are allowed under any node name, as the observer's.
    """
    leaves = set(PARAMETER_SERVICES) | set(LIFECYCLE_SERVICES)
    served = {s for g in grants for s in g.serve if "*" not in s}
    call = {s for s in served if s.rpartition("/")[2] in leaves}
    call |= {s for s in served if s == deploy_names.SERVICE_START}
    return Grant(f"/{OPERATOR}", publish=HIDDEN_TOPICS, call=tuple(sorted(call)),
                 serve=tuple(f"/*/{s}" for s in HIDDEN_SERVICES))


def scenario_grants(robots, shards: int = 1, per_process=(1,)) -> list[Grant]:
    """Return every grant of a scenario's robots.

    Training (``shards``), deployment, the shared processes of every ``robots_per_process``
    in ``per_process`` (``process_grants``; a group two values of R share is made once), the
    observer and the operator. No two enclaves share a name: a node's own has one or two
    components below ``ENCLAVE_ROOT`` (three in a shard: ``shard_k/<robot>/controller``), a
    shared process's three or more, the first (or, in a shard, the second) of them
    ``controllers`` or ``deploy_controllers``, never a shard's.
    """
    grants = training_grants(robots, shards) + deploy_grants(robots)
    shared: list[Grant] = []
    for r in sorted(set(per_process)):
        shared += [g for g in process_grants(robots, r, shards) if g not in shared]
    return grants + shared + [observer_grant(grants), operator_grant(grants)]


def enclaves(grants) -> dict[str, list[Grant]]:
    """Return ``{enclave: its grants}`` in the order of ``grants``: one profile each."""
    out: dict[str, list[Grant]] = {}
    for g in grants:
        out.setdefault(g.enclave, []).append(g)
    return out


def _robot_names(robots) -> tuple[str, ...]:
    robots = tuple(robots)
    if not robots:
        raise ValueError("no robots: expected the scenario's robot names")
    for r in robots:
        if not isinstance(r, str) or not r or not (r[0].isalpha() or r[0] == "_") \
                or not all(c.isalnum() or c == "_" for c in r):
            raise ValueError(f"robot {r!r}: expected a ROS name (letters, digits, '_')")
    if len(set(robots)) != len(robots):
        raise ValueError(f"robots {list(robots)}: a name appears twice")
    return robots

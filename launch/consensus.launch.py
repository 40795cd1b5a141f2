"""The node graph of a scenario: one simulator, one controller per robot, and the learner.

    ros2 launch stl_pi2_ros consensus.launch.py [seed:=1] [iterations:=50] [samples:=100]
        [base_law:=ppc|lin|none] [record_every:=10] [out_dir:=runs/mine] [deploy:=true]
        [learning:=central|robots] [shards:=1] [executor:=events|single]
        [scenario:=consensus.yaml] [params_file:=/path/to/params.yaml] [respawn:=false]
        [robots_per_process:=1] [security:=false] [keystore:=DIR]

The robots are read from the scenario file when the launch runs, so a scenario with other
robots needs no other launch file. ``shards:=S`` starts S simulators, each with its own
controllers, in the namespaces ``/shard_0 .. /shard_{S-1}`` (``S = 1``: no namespace), and the
learner splits every batch across them; ``learning:=robots`` lets every controller learn its
own robot's part (the learner sends only the sample weights). Every node is one process, as
``ros2 run stl_pi2_ros <node> --ros-args ...`` would start it; with ``robots_per_process:=R``
the controllers of R robots share one process and executor (``nodes.controllers``). Controllers and
the learner run on sim time (the simulator's /clock). One source of truth: the scenario file holds
the method, the params file only node and ROS settings; a learner argument left empty keeps the
scenario's value (or the node's default), one given is an explicit override that ``summary.json``
records. When the learner exits (training finished or failed) the whole launch shuts down,
unless it deploys. ``navigation.launch.py`` includes this file with the navigation defaults.

``respawn:=true`` restarts a simulator or a controller that dies (after ``RESPAWN_DELAY`` s):
it rejoins at the next try of the batch (with ``learning:=robots`` a controller first gets its
block back from the learner), and the learner gets ``max_retries`` ``RESPAWN_RETRIES`` (each
try that meets a node still starting fails after the simulator's ``step_timeout``). The run
ends with the same bits as without the crash. The learner is not respawned: a learner that
died is continued with ``resume:=true`` (its ``checkpoint.npz``).

``security:=true`` runs every node in its own SROS2 enclave (``/stl_pi2/<node>``) of the
keystore ``keystore:=DIR`` (default ``ROS_SECURITY_KEYSTORE``), with
``ROS_SECURITY_ENABLE=true`` and ``ROS_SECURITY_STRATEGY=Enforce``: each node may use exactly
its topics and services. Make the keystore with ``stl-pi2 keystore DIR SCENARIO [--shards S]``
(``stl_pi2_ros.security``). With ``robots_per_process:=R > 1`` each ``controllers`` process
runs in one enclave of its robots (``/stl_pi2[/shard_k]/controllers/robot1/robot2``), the union
of their grants, made with ``--robots-per-process R``.

To add a launch argument for the learner, add a line to ``LEARNER_ARGS``.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = "stl_pi2_ros"

#: Launch arguments that override the learner's parameters when not empty:
#: name -> (type, description, what an empty argument means).
LEARNER_ARGS = {
    "seed": (int, "seed of the samples and the noise", "0"),
    "iterations": (int, "PI^2 iterations K", "the scenario's"),
    "samples": (int, "samples N per iteration", "the scenario's"),
    "base_law": (str, "base law: ppc, lin or none", "the scenario's"),
    "record_every": (int, "record iterations 0, 1, every E-th and the last (-1: none)",
                     "the scenario's"),
    "out_dir": (str, "run directory", "runs/<scenario>-<law>-s<seed>"),
    "deploy": (bool, "true: keep running the final policy after training", "the params file's"),
    "learning": (str, "central (the learner samples) or robots (each controller learns its "
                      "robot's part)", "the params file's"),
}

#: Launch arguments of the graph itself (not of one node).
GRAPH_ARGS = {
    "shards": ("1", "simulators S, each with its own controllers, in /shard_0 .. /shard_{S-1}"),
    "executor": ("", "executor of every node: events or single (empty: the params file's, "
                     "else events)"),
    "respawn": ("false", "true: restart a simulator or controller that dies; it rejoins the "
                         "run at the next try of the batch"),
    "robots_per_process": ("1", "controllers per process (one executor): 1 is one process per "
                                "robot; R > 1 starts ceil(M / R) 'controllers' processes"),
    "security": ("false", "true: every node in its own SROS2 enclave of keystore:=DIR "
                          "(Enforce); make it with 'stl-pi2 keystore DIR SCENARIO'"),
    "keystore": ("", "SROS2 keystore of security:=true (empty: ROS_SECURITY_KEYSTORE)"),
}

#: Seconds before a node that died is started again (respawn:=true).
RESPAWN_DELAY = 1.0
#: The learner's max_retries with respawn:=true.
RESPAWN_RETRIES = 10


def resolve(name: str, context) -> str:
    """Resolve the file argument ``name`` (``scenario`` or ``params_file``) to a path.

    A path, or a file name in the package's config/ (``stl_pi2_ros.scenario.files``, the
    resolution the nodes use).
    """
    from stl_pi2_ros.errors import ConfigError
    from stl_pi2_ros.scenario.files import resolve_params, resolve_scenario

    value = LaunchConfiguration(name).perform(context)
    try:
        path = (resolve_scenario if name == "scenario" else resolve_params)(value)
    except ConfigError as e:
        raise RuntimeError(f"{name}:={value!r}: {e}") from None
    return os.path.abspath(path)


def robots_of(scenario: str) -> list:
    from stl_pi2_ros.scenario.yaml12 import load_file       # YAML 1.2, as the nodes read it

    data = load_file(scenario)
    robots = data.get("robots") if isinstance(data, dict) else None
    if not robots or not all(isinstance(r, str) for r in robots):
        raise RuntimeError(f"{scenario}: expected a list of robot names under 'robots'")
    return robots


def secure_node(keystore: str, namespace, name: str) -> dict:
    """Return the ``Node`` arguments that run ``namespace/name`` in its own SROS2 enclave.

    The enclave is of ``keystore`` (empty: ``ROS_SECURITY_KEYSTORE``): ``--enclave`` and the
    environment (``stl_pi2_ros.security.keystore.launch_security``).
    """
    from stl_pi2_ros.security.keystore import launch_security

    fqn = f"/{(namespace or '').strip('/')}/{name}".replace("//", "/")
    try:
        return launch_security(keystore, [fqn])[fqn]
    except ValueError as e:
        raise RuntimeError(f"security:=true: {e}") from None


def _convert(kind, text: str):
    if kind is bool:
        if text.lower() not in ("true", "false"):
            raise RuntimeError(f"expected true or false, got {text!r}")
        return text.lower() == "true"
    if kind is int:
        return int(text)
    return ParameterValue(text, value_type=str)


def _graph(context):
    scenario = resolve("scenario", context)
    params_file = resolve("params_file", context)
    common = {"scenario": scenario}
    executor = LaunchConfiguration("executor").perform(context)
    if executor:
        common["executor"] = executor
    text = LaunchConfiguration("shards").perform(context)
    try:
        shards = int(text)
    except ValueError:
        shards = 0
    if shards < 1:
        raise RuntimeError(f"shards:={text!r}: expected an integer >= 1")
    respawn = _convert(bool, LaunchConfiguration("respawn").perform(context))
    again = {"respawn": True, "respawn_delay": RESPAWN_DELAY} if respawn else {}
    text = LaunchConfiguration("robots_per_process").perform(context)
    try:
        per_process = int(text)
    except ValueError:
        per_process = 0
    if per_process < 1:
        raise RuntimeError(f"robots_per_process:={text!r}: expected an integer >= 1")
    security = _convert(bool, LaunchConfiguration("security").perform(context))
    learner = {**common, "use_sim_time": True, "shards": shards}
    if respawn:
        learner["max_retries"] = RESPAWN_RETRIES
    for name, (kind, _, _) in LEARNER_ARGS.items():
        text = LaunchConfiguration(name).perform(context)
        if text != "":
            learner[name] = _convert(kind, text)
    keystore = LaunchConfiguration("keystore").perform(context)

    def node(**kw):
        # with security:=true, the node's enclave (its fully qualified name under /stl_pi2)
        if security:
            kw.update(secure_node(keystore, kw.get("namespace"), kw["name"]))
        return Node(package=PACKAGE, output="screen", **kw)

    nodes = []
    for k in range(shards):
        ns = f"/shard_{k}" if shards > 1 else ""
        nodes.append(node(executable="simulator", name="simulator", namespace=ns or None,
                          **again,
                          parameters=[params_file, {**common, "publish_clock": k == 0}]))
        if per_process == 1:
            for robot in robots_of(scenario):
                nodes.append(node(executable="controller", name="controller",
                                  namespace=f"{ns}/{robot}", **again,
                                  parameters=[params_file, {**common, "robot": robot,
                                                            "use_sim_time": True}]))
            continue
        from stl_pi2_ros.graph.shards import robot_groups
        from stl_pi2_ros.security.keystore import process_security
        for group in robot_groups(robots_of(scenario), per_process):
            # each node's namespace is <ns>/<robot> (set by the process: a launch namespace
            # would remap every node of it), its robot taken from the namespace; the process
            # has one enclave (an rclpy context has one), the union of its robots' grants
            try:
                secured = process_security(keystore, "controllers", group, per_process, ns) \
                    if security else {}
            except ValueError as e:
                raise RuntimeError(f"security:=true: {e}") from None
            nodes.append(Node(package=PACKAGE, executable="controllers", output="screen", **again,
                              arguments=["--robots", ",".join(group), "--namespace", ns],
                              parameters=[params_file, {**common, "use_sim_time": True}],
                              **secured))
    nodes.append(node(executable="learner", name="learner", parameters=[params_file, learner],
                      on_exit=Shutdown(reason="the learner has exited")))
    return nodes


def generate_launch_description():
    args = [
        DeclareLaunchArgument("scenario", default_value="consensus.yaml",
                              description="scenario YAML: a path or a file in config/"),
        DeclareLaunchArgument("params_file", default_value="consensus_params.yaml",
                              description="node parameters: a path or a file in config/"),
    ]
    args += [DeclareLaunchArgument(name, default_value="", description=f"{text} "
                                   f"(empty: {empty})")
             for name, (_, text, empty) in LEARNER_ARGS.items()]
    args += [DeclareLaunchArgument(name, default_value=default, description=text)
             for name, (default, text) in GRAPH_ARGS.items()]
    return LaunchDescription(args + [OpaqueFunction(function=_graph)])

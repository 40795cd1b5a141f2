r"""Deploy a learned policy: one deploy-mode controller per robot, the monitor, and the plant.

    ros2 launch stl_pi2_ros deploy.launch.py run_dir:=runs/consensus-ppc-s0 \
        [plant:=true|false] [cmd_mode:=holonomic|unicycle] [noise:=true|false] \
        [lockstep:=false|true] [look_ahead:=0.1] [max_linear:=1.0] [max_angular:=4.0] \
        [pose_timeout:=0.5] [pose_type:=pose|odom] [add_drift:=auto|true|false] \
        [use_sim_time:=false] [seed:=0] [noise_std:=-1.0] [start_offset:=0.0] [latency:=0.0] \
        [autostart:=true] [respawn:=false] [security:=false] [keystore:=DIR] \
        [replan:=false [replan_period:=0.2 ...]] [robots_per_process:=1]

Everything comes from the run directory (its scenario.yaml names the robots). Without the
plant the controllers drive whatever publishes ``/<robot>/pose`` (or ``/<robot>/odom`` with
``pose_type:=odom``) and listens on ``/<robot>/cmd_vel``; start them with
``ros2 service call /monitor/start std_srvs/srv/Trigger``. With ``plant:=true`` the plant
simulates the robots and starts the run itself. ``add_drift:=auto`` lets the controllers add
the consensus drift unless the plant does (holonomic robots in the plant).
``lockstep:=true`` (with the plant) runs on the plant's /clock as fast as the commands come,
and the plant waits for the monitor too, so its verdict is exact. ``latency:=S`` (with the
plant; seconds, a whole number of steps d): the controllers see the state d steps late (their
pose inputs are remapped to the plant's ``/<robot>/pose_delayed``), the definition of
``stl-pi2 evaluate --latency``. If a node refuses its parameters (a bad run directory), the
whole launch stops.

The deploy controllers are managed (lifecycle) nodes. Started in order (the monitor, the
controllers, then the plant, which waits for every controller and the monitor to say
``/deploy/ready``), they configure and activate themselves with ``autostart:=true`` (the
default); with ``autostart:=false`` they wait, unconfigured, for
``ros2 lifecycle set /<robot>/deploy_controller configure`` and ``... activate``, and the plant
waits with them. Each node's own names are node-relative (``~/cmd_vel``, ``~/verdict``, ...)
and remapped here to the names users see: ``/<robot>/cmd_vel``, ``/<robot>/policy_input``,
``/monitor/*``.
``respawn:=true`` restarts a controller or the plant that dies (after ``RESPAWN_DELAY`` s)
instead of stopping the launch; the monitor's exit (the verdict) still ends it.
``security:=true`` runs every node in its own SROS2 enclave (``/stl_pi2/<node>``) of
``keystore:=DIR`` (default ``ROS_SECURITY_KEYSTORE``), Enforce, as ``consensus.launch.py``
does; ``stl-pi2 keystore DIR SCENARIO`` makes it (the run's scenario, or any with its robots).
The replanner too (``/stl_pi2/replanner``); with ``robots_per_process:=R > 1`` each
``deploy_controllers`` process runs in one enclave of its robots
(``/stl_pi2/deploy_controllers/robot1/robot2``), made by ``stl-pi2 keystore DIR SCENARIO
--robots-per-process R``.

``replan:=true`` also starts the ``replanner`` (docs/replanning.md), with the launch arguments
``replan_period``, ``replan_iterations``, ``replan_samples``, ``replan_delay``, ``replan_cov``,
``replan_margin``, ``replan_lam``, ``replan_initial_iterations``, ``replan_initial_cov``,
``replan_refine_iterations``, ``replan_budget`` (its parameters; ``replan_cov``,
``replan_lam``, ``replan_initial_cov`` and ``replan_budget`` 0, ``replan_margin`` and
``replan_delay`` negative for the derived defaults) and the plant's ``seed`` and ``latency``; the
controllers follow its plans on ``/deploy/plan``, the plant waits for its pre-start plan (and in
lockstep for its acknowledgement of every step), the verdict adds ``replans`` and
``plan_latency_ms``. A replanner that dies leaves the controllers on its last plan and does not
end the launch.

``robots_per_process:=R`` (R > 1) runs the deploy controllers of R robots in one process and
executor (``deploy_controllers``, ceil(M / R) processes), fewer Python processes on a small
machine; the nodes, names, parameters and lifecycle services are those of one per process.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node as RosNode

PACKAGE = "stl_pi2_ros"

#: name -> (default, description); run_dir has no default: it is required
ARGUMENTS = {
    "plant": ("false", "true: simulate the robots with the plant (one rollout)"),
    "cmd_mode": ("holonomic", "holonomic (linear.x/y) or unicycle (linear.x, angular.z)"),
    "noise": ("true", "plant: process noise (the scenario's std, or 0.2 m/s)"),
    "lockstep": ("false", "plant: run on its /clock in lockstep (true) or in real time"),
    "look_ahead": ("0.1", "unicycle: distance (m) of the point that follows the policy"),
    "max_linear": ("1.0", "unicycle: speed limit (m/s)"),
    "max_angular": ("4.0", "unicycle: turn-rate limit (rad/s)"),
    "pose_timeout": ("0.5", "seconds after which a pose is stale and the robot stops"),
    "pose_type": ("pose", "pose (PoseStamped on /<robot>/pose) or odom (Odometry on "
                          "/<robot>/odom), for every robot"),
    "add_drift": ("auto", "controllers send f_i(x) + u_i (true) or u_i (false); auto: false "
                          "exactly when the plant adds the coupling"),
    "use_sim_time": ("false", "nodes on /clock (forced true with lockstep)"),
    "seed": ("0", "plant: seed of the noise"),
    "noise_std": ("-1.0", "plant: noise std (m/s); negative: the scenario's process_noise.std, "
                          "or 0.2 m/s if it has none"),
    "start_offset": ("0.0", "plant: metres; each start drawn uniformly in a disc of this "
                            "radius (as stl-pi2 evaluate --start-offset), seeded by seed"),
    "latency": ("0.0", "plant: seconds (a whole number of steps) by which the controllers see "
                       "the state late"),
    "autostart": ("true", "configure and activate the (lifecycle) deploy controllers at once; "
                          "false: by hand with 'ros2 lifecycle set'"),
    "respawn": ("false", "true: restart a controller or the plant that dies"),
    "security": ("false", "true: every node in its own SROS2 enclave of keystore:=DIR "
                          "(Enforce); make it with 'stl-pi2 keystore DIR SCENARIO'"),
    "keystore": ("", "SROS2 keystore of security:=true (empty: ROS_SECURITY_KEYSTORE)"),
}

#: The replanner's launch arguments (replan:=true): name -> (default, type, description), the
#: defaults of stl_pi2_ros.deploy.replan.ReplanSettings (0 for replan_cov, replan_lam,
#: replan_initial_cov and replan_budget, -1 for replan_margin and replan_delay: the derived
#: defaults; test_replan checks they agree).
REPLAN_ARGUMENTS = {
    "replan_period": ("0.2", float, "replanner: seconds between cycles"),
    "replan_iterations": ("3", int, "replanner: PI2 iterations per cycle"),
    "replan_samples": ("50", int, "replanner: rollouts per iteration"),
    "replan_delay": ("-1.0", float, "replanner: seconds from the poses to the plan's first "
                                    "step (negative: 0.05 in lockstep, 0.1 in real time)"),
    "replan_cov": ("0.0", float, "replanner: per-step covariance (0: pi2.cov_init / 10)"),
    "replan_margin": ("-1.0", float, "replanner: plan for rho >= rho_min + margin "
                                     "(negative: 2 rho_min)"),
    "replan_lam": ("0.0", float, "replanner: penalty weight (0: 100 pi2.lam_end)"),
    "replan_initial_iterations": ("100", int, "replanner: iterations of the pre-start cycle"),
    "replan_initial_cov": ("0.0", float, "replanner: per-step covariance of the pre-start "
                                         "cycle (0: pi2.cov_init / 3)"),
    "replan_refine_iterations": ("100", int, "replanner: iterations of the pre-start "
                                             "cycle's refinement (0: none)"),
    "replan_budget": ("0.0", float, "replanner, real time: seconds a cycle may iterate "
                                    "(0: 0.8 replan_delay)"),
}
ARGUMENTS["replan"] = ("false", "true: start the replanner; the controllers follow its plans")
ARGUMENTS["robots_per_process"] = ("1", "deploy controllers per process (one executor): 1 is "
                                        "one process per robot; R > 1 starts ceil(M / R) "
                                        "'deploy_controllers' processes")

#: Seconds before a node that died is started again (respawn:=true).
RESPAWN_DELAY = 1.0

#: The controllers' node-relative outputs and the names they are remapped to (as
#: stl_pi2_ros.nodes.deploy_common.controller_remaps; the launch file does not import rclpy
#: code), and the monitor's.
CONTROLLER_OUTPUTS = ("cmd_vel", "policy_input", "plan_stats")
MONITOR_NAMES = ("robustness", "verdict", "start", "ack")


def _bool(name: str, text: str) -> bool:
    if text.lower() not in ("true", "false"):
        raise RuntimeError(f"{name}:={text!r}: expected true or false")
    return text.lower() == "true"


def _float(name: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise RuntimeError(f"{name}:={text!r}: expected a number") from None


def secure_node(keystore: str, namespace, name: str) -> dict:
    """Return the ``Node`` arguments that run ``namespace/name`` in its own SROS2 enclave.

    The enclave is of ``keystore`` (empty: ``ROS_SECURITY_KEYSTORE``): ``--enclave`` and the
    environment (``stl_pi2_ros.security.keystore.launch_security``).
    """
    try:
        from stl_pi2_ros.security.keystore import launch_security
    except ImportError as e:
        raise RuntimeError(f"security:=true needs the package stl_pi2_ros importable: {e}") \
            from None
    fqn = f"/{(namespace or '').strip('/')}/{name}".replace("//", "/")
    try:
        return launch_security(keystore, [fqn])[fqn]
    except ValueError as e:
        raise RuntimeError(f"security:=true: {e}") from None


def secure_process(keystore: str, robots, per_process: int) -> dict:
    """Return the ``Node`` arguments that run a ``deploy_controllers`` process in its enclave.

    The enclave of the process of ``robots`` (``stl_pi2_ros.security.keystore.
    process_security``), the union of its robots' grants.
    """
    from stl_pi2_ros.security.keystore import process_security

    try:
        return process_security(keystore, "deploy_controllers", robots, per_process)
    except ValueError as e:
        raise RuntimeError(f"security:=true: {e}") from None


def robots_of(run_dir: str) -> list:
    """Return the robots of a run directory, refusing a missing or inconsistent one.

    The full check is ``stl_pi2_ros.deploy.run.load_run`` (the nodes repeat it); if the launch
    process cannot import the package, the robots are read from scenario.yaml alone.
    """
    if not run_dir:
        raise RuntimeError("run_dir:=... is required: the output directory of 'stl-pi2 train'")
    try:
        from stl_pi2_ros.deploy.run import load_run
    except ImportError:
        load_run = None
    if load_run is not None:
        try:
            return list(load_run(run_dir).scenario.robots)
        except ValueError as e:
            raise RuntimeError(f"refusing to deploy: {e}") from None
    path = os.path.join(run_dir, "scenario.yaml")
    if not os.path.isfile(path):
        raise RuntimeError(f"refusing to deploy: {path}: no such file")
    from stl_pi2_ros.scenario.yaml12 import load_file       # YAML 1.2, as the nodes read it

    try:
        data = load_file(path)
    except ValueError as e:
        raise RuntimeError(f"refusing to deploy: {e}") from None
    robots = data.get("robots") if isinstance(data, dict) else None
    if not robots or not all(isinstance(r, str) for r in robots):
        raise RuntimeError(f"refusing to deploy: {path}: expected a list of robot names")
    return robots


def _nodes(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    run_dir = os.path.abspath(LaunchConfiguration("run_dir").perform(context))
    robots = robots_of(run_dir)
    plant = _bool("plant", arg["plant"])
    noise = _bool("noise", arg["noise"])
    lockstep = _bool("lockstep", arg["lockstep"])
    if lockstep and not plant:
        raise RuntimeError("lockstep:=true needs plant:=true (the plant owns /clock)")
    mode = arg["cmd_mode"]
    if mode not in ("holonomic", "unicycle"):
        raise RuntimeError(f"cmd_mode:={mode!r}: expected holonomic or unicycle")
    plant_adds_drift = plant and mode == "holonomic"
    if arg["add_drift"] == "auto":
        add_drift = not plant_adds_drift
    else:
        add_drift = _bool("add_drift", arg["add_drift"])
    look_ahead = _float("look_ahead", arg["look_ahead"])
    latency = _float("latency", arg["latency"])
    if latency and not plant:
        raise RuntimeError("latency:=... needs plant:=true (the plant delays what the "
                           "controllers see)")
    if latency and arg["pose_type"] != "pose":
        raise RuntimeError("latency:=... needs pose_type:=pose (the plant publishes the "
                           "delayed poses as PoseStamped)")
    delayed = [(f"/{r}/pose", f"/{r}/pose_delayed") for r in robots] if latency else []
    max_linear = _float("max_linear", arg["max_linear"])
    sim_time = lockstep or _bool("use_sim_time", arg["use_sim_time"])
    poses = {f"{r}.pose_type": arg["pose_type"] for r in robots}
    common = {"run_dir": run_dir, "use_sim_time": sim_time, "sync": lockstep}
    stop = Shutdown(reason="a deployment node has exited")
    respawn = _bool("respawn", arg["respawn"])
    # a node that is respawned must not stop the launch when it dies
    again = ({"respawn": True, "respawn_delay": RESPAWN_DELAY} if respawn
             else {"on_exit": stop})
    autostart = _bool("autostart", arg["autostart"])
    replan = _bool("replan", arg["replan"])
    follow = {"wait_for_replanner": True} if replan else {}
    security = _bool("security", arg["security"])
    per_process = _per_process(arg["robots_per_process"])

    def Node(**kw):                      # noqa: N802 (launch_ros's Node, secured if asked)
        if security:
            kw.update(secure_node(arg["keystore"], kw.get("namespace"), kw["name"]))
        return RosNode(**kw)

    nodes = [Node(
        package=PACKAGE, executable="monitor", name="monitor", output="screen", on_exit=stop,
        remappings=[(f"~/{n}", f"/monitor/{n}") for n in MONITOR_NAMES],
        parameters=[{**common, **poses, "max_linear": max_linear, "plan_stats": replan,
                     "look_ahead": look_ahead if mode == "unicycle" else 0.0}])]
    controller = {**common, **poses, "cmd_mode": mode, "autostart": autostart, **follow,
                  "add_drift": add_drift, "look_ahead": look_ahead, "max_linear": max_linear,
                  "max_angular": _float("max_angular", arg["max_angular"]),
                  "pose_timeout": _float("pose_timeout", arg["pose_timeout"])}
    if per_process == 1:
        for robot in robots:
            nodes.append(Node(
                package=PACKAGE, executable="deploy_controller", name="deploy_controller",
                namespace=robot, output="screen", **again,
                remappings=[(f"~/{n}", f"/{robot}/{n}") for n in CONTROLLER_OUTPUTS] + delayed,
                parameters=[{**controller, "robot": robot}]))
    else:
        # several robots' controllers per process (nodes.deploy_controllers): each node in its
        # robot's namespace, its robot from it, its outputs remapped by the process itself;
        # one enclave per process (an rclpy context has one), the union of its robots' grants
        from stl_pi2_ros.graph.shards import robot_groups
        for group in robot_groups(robots, per_process):
            secured = secure_process(arg["keystore"], group, per_process) if security else {}
            nodes.append(RosNode(
                package=PACKAGE, executable="deploy_controllers", output="screen", **again,
                arguments=["--robots", ",".join(group)], remappings=delayed,
                parameters=[controller], **secured))
    if replan:
        nodes.append(Node(**_replanner(context, common, poses, arg, mode, look_ahead,
                                       max_linear, latency)))
    if plant:
        nodes.append(Node(
            package=PACKAGE, executable="plant", name="plant", output="screen", **again,
            parameters=[{"run_dir": run_dir, "robot_model": mode, **follow,
                         "add_drift": plant_adds_drift, "noise": noise, "lockstep": lockstep,
                         "seed": int(arg["seed"]), "latency": latency,
                         "noise_std": _float("noise_std", arg["noise_std"]),
                         "start_offset": _float("start_offset", arg["start_offset"]),
                         "use_sim_time": False if lockstep else sim_time,
                         "look_ahead": look_ahead if mode == "unicycle" else 0.0}]))
    return nodes


def _per_process(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise RuntimeError(f"robots_per_process:={text!r}: expected an integer >= 1")
    return value


def _replanner(context, common, poses, arg, mode, look_ahead, max_linear, latency):
    """Return the ``Node`` arguments of the replanner of replan:=true.

    Its exit does not end the launch.
    """
    params = {}
    for name, (_, kind, _) in REPLAN_ARGUMENTS.items():
        text = LaunchConfiguration(name).perform(context)
        try:
            params[name] = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise RuntimeError(f"{name}:={text!r}: expected {what}") from None
    return dict(
        package=PACKAGE, executable="replanner", name="replanner", output="screen",
        parameters=[{**common, **poses, **params, "seed": int(arg["seed"]), "latency": latency,
                     "max_linear": max_linear,
                     "look_ahead": look_ahead if mode == "unicycle" else 0.0}])


def generate_launch_description():
    args = [DeclareLaunchArgument("run_dir", description="run directory of 'stl-pi2 train' "
                                  "(scenario.yaml, summary.json, theta.npz)")]
    args += [DeclareLaunchArgument(name, default_value=default, description=text)
             for name, (default, text) in ARGUMENTS.items()]
    args += [DeclareLaunchArgument(name, default_value=default, description=text)
             for name, (default, _, text) in REPLAN_ARGUMENTS.items()]
    return LaunchDescription(args + [OpaqueFunction(function=_nodes)])

"""The names of the deployment graph (topics, services, leaves), as plain Python (no rclpy).

The deployment nodes (``nodes/deploy_common.py`` and the nodes that import it) and the SROS2
permissions (``security/permissions.py``) read their names here, so a renamed topic is renamed
for both. A node's own topics and services are node-relative (``~/...``, ROS convention), and
resolve to the names below under the node names of deploy.launch.py, which also remaps them
explicitly: the monitor's ``~/x`` is ``/monitor/x``; a controller's ``~/cmd_vel`` and
``~/policy_input`` are remapped to ``/<robot>/cmd_vel`` and ``/<robot>/policy_input``. Names
shared by the whole deployment (``/deploy/*``, ``/clock``) and the robots' own topics as
inputs (``/<robot>/pose``, ``/<robot>/cmd_vel`` in the plant) stay absolute.
"""

from __future__ import annotations

#: The node names of deploy.launch.py (a controller's in its robot's namespace).
MONITOR = "monitor"
PLANT = "plant"
DEPLOY_CONTROLLER = "deploy_controller"
#: The shared start of the policy: ``std_msgs/Header``, ``stamp`` = t_0 on the nodes' clock.
TOPIC_START = "/deploy/start"
#: The monitor's outputs.
TOPIC_ROBUSTNESS = "/monitor/robustness"
TOPIC_VERDICT = "/monitor/verdict"
#: The monitor's service that publishes a start ``start_delay`` seconds ahead.
SERVICE_START = "/monitor/start"
#: The monitor's acknowledgement of each lockstep step, which the plant waits for.
TOPIC_ACK = "/monitor/ack"
#: Readiness of the controllers and the monitor, which the plant waits for.
TOPIC_READY = "/deploy/ready"
#: The replanner (``replan:=true``): its node name, also its name on /deploy/ready and in the
#: plant's lockstep (``barrier.REPLANNER``); its plans (``std_msgs/Float64MultiArray``,
#: ``graph.protocol.PlanHeader``, latched); its acknowledgement of each lockstep step.
REPLANNER = "replanner"
TOPIC_PLAN = "/deploy/plan"
TOPIC_REPLANNER_ACK = "/deploy/replanner_ack"
#: Sim time (the plant's, in lockstep).
TOPIC_CLOCK = "/clock"
#: A robot's velocity command (the leaf under its robot's name).
CMD_VEL_LEAF = "cmd_vel"
#: Each controller's inputs (the leaf under its robot's name).
INPUT_LEAF = "policy_input"
#: Each controller's plan statistics at the horizon (``std_msgs/String`` JSON, latched:
#: ``robot``, ``replans``, ``latencies_ms``), for the monitor's verdict (the leaf).
PLAN_STATS_LEAF = "plan_stats"
#: The node-relative names of a controller's outputs, and of the monitor's.
CONTROLLER_OUTPUTS = {CMD_VEL_LEAF: f"~/{CMD_VEL_LEAF}", INPUT_LEAF: f"~/{INPUT_LEAF}",
                      PLAN_STATS_LEAF: f"~/{PLAN_STATS_LEAF}"}
MONITOR_NAMES = {"robustness": "~/robustness", "verdict": "~/verdict", "start": "~/start",
                 "ack": "~/ack"}
#: The poses a controller sees under the plant's ``latency`` (the leaf under the robot's name).
DELAYED_LEAF = "pose_delayed"
#: The leaf of each pose type (``<robot>.pose_type``): PoseStamped and Odometry.
POSE_LEAVES = {"pose": "pose", "odom": "odom"}


def controller_remaps(robot: str) -> list[tuple[str, str]]:
    """Return the remaps that give a controller of ``robot`` its resolved output names."""
    return [(name, f"/{robot}/{leaf}") for leaf, name in CONTROLLER_OUTPUTS.items()]


def monitor_remaps() -> list[tuple[str, str]]:
    """Return the remaps that keep the monitor's names ``/monitor/*``, whatever its name."""
    return [(name, f"/{MONITOR}/{name[2:]}") for name in MONITOR_NAMES.values()]

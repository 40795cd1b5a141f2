"""Deploying a learned policy on robots or simulators that speak standard ROS topics (no rclpy).

The nodes ``deploy_controller``, ``plant`` and ``monitor`` (``stl_pi2_ros/nodes/``) are thin
adapters around these plain classes:

================  ===========================================================================
module            concept
================  ===========================================================================
``run``           a trained run directory, loaded and checked (``load_run``, ``DeployedRun``)
``policy``        the command ``sat(u_hat(x, t) + k_t)`` of one robot, the drift, needed poses
``unicycle``      the look-ahead point transformation, unicycle kinematics, frames
``timing``        the shared start, the policy step, stale poses
``controller``    ``ControllerCore``: poses and clock in, one robot's command out
``monitor``       ``OnlineMonitor``/``MonitorCore``: the STL robustness online, the verdict
``plant``         ``PlantCore``: one rollout driven by velocity commands, with a latency
``barrier``       ``StartGate``, ``CommandBarrier``: the plant waits for everyone, then per step
``pose_filter``   ``PoseFilter``: the poses a controller or the monitor must not use
================  ===========================================================================
"""

from .controller import CommandSettings, ControllerCore
from .monitor import MonitorCore, OnlineMonitor
from .barrier import CommandBarrier, StartGate
from .plant import HeldCommands, PlantCore
from .pose_filter import PoseFilter
from .planbook import PlanBook
from .policy import DeployPolicy, needed_robots
from .replan import Plan, ReplanSettings, Replanner
from .run import DeployedRun, load_run

__all__ = ["CommandSettings", "ControllerCore", "MonitorCore", "OnlineMonitor",
           "CommandBarrier", "StartGate", "HeldCommands", "PlantCore", "PoseFilter", "DeployPolicy", "needed_robots",
           "DeployedRun", "load_run", "Plan", "PlanBook", "ReplanSettings", "Replanner"]

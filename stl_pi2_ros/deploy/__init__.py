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
``plant``         ``PlantCore``: one rollout driven by velocity commands; lockstep barrier
================  ===========================================================================
"""

from .controller import CommandSettings, ControllerCore
from .monitor import MonitorCore, OnlineMonitor
from .plant import CommandBarrier, HeldCommands, PlantCore
from .policy import DeployPolicy, needed_robots
from .run import DeployedRun, load_run

__all__ = ["CommandSettings", "ControllerCore", "MonitorCore", "OnlineMonitor",
           "CommandBarrier", "HeldCommands", "PlantCore", "DeployPolicy", "needed_robots",
           "DeployedRun", "load_run"]

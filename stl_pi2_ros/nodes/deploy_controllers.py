"""Several robots' deploy controllers in one process: one ``DeployControllerNode`` per robot.

    ros2 run stl_pi2_ros deploy_controllers --robots robot1,robot2,robot3 \
        --ros-args -p run_dir:=RUN [-p sync:=true ...]

Each node is exactly the ``deploy_controller`` executable's (``nodes.deploy_controller``), in
the robot's namespace ``/<robot>`` with the node name ``deploy_controller``, its robot taken
from the namespace, its outputs remapped to ``/<robot>/cmd_vel``, ``/<robot>/policy_input`` and
``/<robot>/plan_stats`` as ``deploy.launch.py`` remaps a single one; its lifecycle services are
``/<robot>/deploy_controller/*``. Only the process and the executor (which serves the nodes'
callbacks in turn) are shared: fewer Python processes on a small machine
(``deploy.launch.py robots_per_process:=R``). The parameters given apply to every node; give no
``robot`` parameter and no namespace or node-name remap (``-r __ns:=``): they would apply to
every node alike.
"""

from __future__ import annotations

import sys

from .controllers import parse
from .common import spin_nodes
from .deploy_common import controller_remaps


def node_args(robot: str) -> list[str]:
    """Return the node's own command-line arguments: its output remaps (``controller_remaps``)."""
    args = ["--ros-args"]
    for src, dst in controller_remaps(robot):
        args += ["-r", f"{src}:={dst}"]
    return args


def main(args=None) -> int:
    from rclpy.utilities import remove_ros_args

    from .deploy_controller import DeployControllerNode

    argv = sys.argv if args is None else args
    own = parse(remove_ros_args(argv)[1:])
    factories = [lambda r=r: DeployControllerNode(namespace=f"{own.namespace}/{r}",
                                                  cli_args=node_args(r))
                 for r in own.robots]
    return spin_nodes("deploy_controllers", factories, argv)


if __name__ == "__main__":
    sys.exit(main())

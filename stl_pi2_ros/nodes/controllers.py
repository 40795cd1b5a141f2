"""Several robots' controllers in one process: one ``ControllerNode`` per robot, one executor.

    ros2 run stl_pi2_ros controllers --robots robot1,robot2,robot3 [--namespace /shard_0] \
        --ros-args --params-file consensus_params.yaml -p scenario:=consensus.yaml

Each node is exactly the ``controller`` executable's (``nodes.controller``), in the namespace
``<namespace>/<robot>`` with the node name ``controller``, so topics, parameters and the
params file's ``/**/controller`` section are those of one controller per process; only the
process (and the executor, which serves the nodes' callbacks in turn) is shared. With 48
robots on two cores, 48 processes measure the scheduler; ``robots_per_process:=R`` of
``consensus.launch.py`` starts ``ceil(M / R)`` of these instead. Do not give this executable a
ROS namespace remap (``-r __ns:=``): it would put every node in the same namespace.
"""

from __future__ import annotations

import argparse
import sys

from .common import spin_nodes


def parse(argv) -> argparse.Namespace:
    """The process's own arguments (everything before ``--ros-args``)."""
    p = argparse.ArgumentParser(prog="controllers", description=__doc__.split("\n")[0])
    p.add_argument("--robots", required=True,
                   help="comma-separated robot names, one controller node each")
    p.add_argument("--namespace", default="",
                   help="namespace above the robots' (a shard's, e.g. /shard_0)")
    args = p.parse_args(argv)
    args.robots = [r for r in args.robots.split(",") if r]
    if not args.robots or len(set(args.robots)) != len(args.robots):
        p.error(f"--robots {','.join(args.robots)!r}: expected distinct robot names")
    args.namespace = "/" + args.namespace.strip("/") if args.namespace.strip("/") else ""
    return args


def main(args=None) -> int:
    from rclpy.utilities import remove_ros_args

    from .controller import ControllerNode

    argv = sys.argv if args is None else args
    own = parse(remove_ros_args(argv)[1:])
    factories = [lambda r=r: ControllerNode(namespace=f"{own.namespace}/{r}")
                 for r in own.robots]
    return spin_nodes("controllers", factories, argv)


if __name__ == "__main__":
    sys.exit(main())

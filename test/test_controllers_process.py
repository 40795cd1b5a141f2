"""Several controllers in one process (``robots_per_process``): the grouping, the process's
arguments, and (with rclpy) the nodes it makes.
"""


import pytest

from stl_pi2_ros.graph.shards import robot_groups


def test_robot_groups_cut_the_robots_in_order():
    robots = [f"robot{i}" for i in range(1, 8)]
    assert robot_groups(robots, 1) == [[r] for r in robots]
    assert robot_groups(robots, 3) == [robots[0:3], robots[3:6], robots[6:7]]
    assert robot_groups(robots, 7) == [robots] == robot_groups(robots, 100)
    assert [r for g in robot_groups(robots, 2) for r in g] == robots
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="robots_per_process"):
            robot_groups(robots, bad)


def test_the_process_arguments():
    pytest.importorskip("rclpy")
    from stl_pi2_ros.nodes.controllers import parse

    a = parse(["--robots", "robot1,robot2", "--namespace", "shard_0/"])
    assert a.robots == ["robot1", "robot2"] and a.namespace == "/shard_0"
    assert parse(["--robots", "robot3"]).namespace == ""
    with pytest.raises(SystemExit):
        parse(["--robots", "robot1,robot1"])


def test_launch_starts_one_controllers_process_per_group(config_dir, launch_module):
    mod = launch_module("consensus")
    from launch import LaunchContext
    from launch.actions import OpaqueFunction

    ld = mod.generate_launch_description()
    ctx = LaunchContext()
    for a in ld.entities:
        if hasattr(a, "default_value"):
            a.visit(ctx)
    ctx.launch_configurations["robots_per_process"] = "2"
    graph = [e for e in ld.entities if isinstance(e, OpaqueFunction)][0]
    nodes = graph.execute(ctx)
    kinds = [n.node_executable for n in nodes]
    assert kinds == ["simulator", "controllers", "controllers", "learner"]
    ctx.launch_configurations["robots_per_process"] = "0"
    with pytest.raises(RuntimeError, match="robots_per_process"):
        graph.execute(ctx)


def test_one_process_holds_one_controller_node_per_robot(config_dir):
    rclpy = pytest.importorskip("rclpy")
    from stl_pi2_ros.nodes.controller import ControllerNode

    rclpy.init(args=["--ros-args", "-p", f"scenario:={config_dir / 'consensus.yaml'}"])
    try:
        nodes = [ControllerNode(namespace=f"/shard_1/{r}") for r in ("robot1", "robot3")]
        assert [n.robot for n in nodes] == ["robot1", "robot3"]
        assert [n.get_fully_qualified_name() for n in nodes] == [
            "/shard_1/robot1/controller", "/shard_1/robot3/controller"]
        assert [n.prefix for n in nodes] == ["/shard_1", "/shard_1"]
        for n in nodes:
            n.destroy_node()
    finally:
        rclpy.try_shutdown()

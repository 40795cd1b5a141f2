"""The node graph of the navigation scenario: ``consensus.launch.py`` with other defaults.

    ros2 launch stl_pi2_ros navigation.launch.py [scenario:=navigation_noisy.yaml] [seed:=1] ...

See ``consensus.launch.py`` for the arguments.
"""

import importlib.util
import os


def _graph_launch():
    here = os.path.dirname(os.path.realpath(__file__))
    spec = importlib.util.spec_from_file_location(
        "stl_pi2_ros_graph_launch", os.path.join(here, "consensus.launch.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def generate_launch_description():
    return _graph_launch().graph_launch_description("navigation.yaml", "navigation_params.yaml")

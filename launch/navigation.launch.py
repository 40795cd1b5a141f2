"""The node graph of the navigation scenario: ``consensus.launch.py`` with other defaults.

    ros2 launch stl_pi2_ros navigation.launch.py [scenario:=navigation_noisy.yaml] [seed:=1] ...

It includes ``consensus.launch.py`` (``IncludeLaunchDescription``), passing it the navigation
scenario and params file as the defaults of ``scenario`` and ``params_file``; every other
argument is that file's (``ros2 launch stl_pi2_ros navigation.launch.py --show-args``).
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration

#: name -> (default, description): the arguments whose defaults differ from consensus.launch.py
DEFAULTS = {
    "scenario": ("navigation.yaml", "scenario YAML: a path or a file in config/"),
    "params_file": ("navigation_params.yaml", "node parameters: a path or a file in config/"),
}


def generate_launch_description():
    args = [DeclareLaunchArgument(name, default_value=default, description=text)
            for name, (default, text) in DEFAULTS.items()]
    # a plain path (the file beside this one), not a substitution: the launch system can then
    # read the included description before running it, so --show-args lists its arguments
    here = os.path.dirname(os.path.realpath(__file__))
    graph = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(os.path.join(here, "consensus.launch.py")),
        launch_arguments={name: LaunchConfiguration(name) for name in DEFAULTS}.items())
    return LaunchDescription(args + [graph])

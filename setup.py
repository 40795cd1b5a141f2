"""ament_python package stl_pi2_ros; also a plain pip-installable Python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = "stl_pi2_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.json")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    python_requires=">=3.10",
    install_requires=[
        "setuptools",
        "numpy>=1.24",
        "scipy>=1.10",
        "numba>=0.58",
        "ruamel.yaml>=0.17.21",
        "mcap>=1.1",
        "mcap-ros2-support>=0.5",
        "rosbags>=0.10.4",
        "zstandard>=0.21",
        "matplotlib>=3.6",
        "tqdm>=4.60",
        "threadpoolctl>=3.1",
        "joblib>=1.3",
    ],
    extras_require={
        "test": ["pytest>=7", "hypothesis>=6.80"],
        # the documentation site: sphinx-build -W -b html docs docs/_build/html (docs/testing.md)
        "docs": ["sphinx>=7.2", "myst-parser>=2.0", "numpydoc>=1.6", "pydata-sphinx-theme>=0.15"],
        # the ament linters' checks (setup.cfg [flake8]; .ci/run)
        "lint": ["flake8>=7", "flake8-docstrings>=1.7"],
    },
    zip_safe=True,
    # a team, not a person; the address is a placeholder under the reserved example.com domain
    # (catkin_pkg needs a well-formed e-mail), see README "Package metadata"
    maintainer="stl_pi2_ros maintainers",
    maintainer_email="stl-pi2-ros-maintainers@example.com",
    description="PPC-guided PI^2 policy improvement for signal temporal logic tasks, "
                "as ROS 2 Jazzy nodes and a one-process CLI",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "stl-pi2 = stl_pi2_ros.cli:main",
            "simulator = stl_pi2_ros.nodes.simulator:main",
            "controller = stl_pi2_ros.nodes.controller:main",
            "controllers = stl_pi2_ros.nodes.controllers:main",
            "learner = stl_pi2_ros.nodes.learner:main",
            "deploy_controller = stl_pi2_ros.nodes.deploy_controller:main",
            "deploy_controllers = stl_pi2_ros.nodes.deploy_controllers:main",
            "plant = stl_pi2_ros.nodes.plant:main",
            "monitor = stl_pi2_ros.nodes.monitor:main",
            "replanner = stl_pi2_ros.nodes.replanner:main",
        ],
    },
)

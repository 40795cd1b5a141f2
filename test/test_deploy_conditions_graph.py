"""The deployment-trained policy, deployed as users deploy it, gives evaluate's figures.

``ros2 launch stl_pi2_ros deploy.launch.py ... lockstep:=true`` with the plant's noise, start
offset and latency (the scenario's ``deployment:`` section) gives
``stl-pi2 evaluate --deployment``'s figures within sampling error (issue #16, checks).
``R`` launches per scenario (``STL_PI2_GRAPH_RUNS``, default 20), one seed each; slow: every
launch starts its processes.

Needs the package installed for ``ros2 launch`` (colcon build --symlink-install of this tree).
"""

import os
import shutil

import pytest

rclpy = pytest.importorskip("rclpy")

from stl_pi2_ros.deploy.run import load_run  # noqa: E402

from deploy_runs import make_run  # noqa: E402
from graph_conditions import compare, evaluate_deployment, launch_once  # noqa: E402
from ros_domain import domain_id  # noqa: E402

pytestmark = pytest.mark.slow
RUNS = int(os.environ.get("STL_PI2_GRAPH_RUNS", "20"))
#: small trainings under the deployment conditions (train_under: deployment of the configs)
SPECS = {"navigation": ("navigation_deploy.yaml", 0, 3, 30),
         "consensus": ("consensus_deploy.yaml", 0, 2, 8)}


@pytest.mark.skipif(shutil.which("ros2") is None, reason="ros2 launch is not on PATH")
@pytest.mark.parametrize("which", ["navigation", "consensus"])
def test_deployment_conditions_through_the_launch_give_evaluates_figures(which, config_dir,
                                                                         tmp_path):
    run_dir = tmp_path / which
    make_run(config_dir, run_dir, SPECS[which])
    evaluation = evaluate_deployment(run_dir)
    conditions = evaluation["conditions"]
    assert conditions["noise_std"] and conditions["start_offset"] > 0
    verdicts = [launch_once(run_dir, conditions, seed, domain=domain_id())
                for seed in range(RUNS)]
    out = compare(verdicts, evaluation, load_run(run_dir).scenario.rho_min)
    assert out["held_samples_max"] == 0, out
    assert abs(out["share_rho_min"] - out["evaluate_share_rho_min"]) <= out["share_tol"], out
    assert abs(out["cost_mean"] - out["evaluate_cost_mean"]) <= out["cost_tol"], out
    assert abs(out["rho_mean"] - out["evaluate_rho_mean"]) <= out["rho_tol"], out

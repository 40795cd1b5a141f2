import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def config_dir():
    return ROOT / "config"


@pytest.fixture(scope="session")
def consensus(config_dir):
    from stl_pi2_ros import load_scenario
    return load_scenario(config_dir / "consensus.yaml")


@pytest.fixture(scope="session")
def navigation(config_dir):
    from stl_pi2_ros import load_scenario
    return load_scenario(config_dir / "navigation.yaml")


@pytest.fixture(scope="session")
def navigation_noisy(config_dir):
    from stl_pi2_ros import load_scenario
    return load_scenario(config_dir / "navigation_noisy.yaml")

#: trained run directories for the deployment tests (fixtures nav_run, consensus_run, run_copy)
pytest_plugins = ["deploy_runs"]

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def config_dir():
    return ROOT / "config"


@pytest.fixture(scope="session")
def launch_module():
    """``load(NAME)``: the module of ``launch/NAME.launch.py``.

    Skips the test without the launch packages, which the launch files import.
    """
    import importlib.util

    def load(name):
        pytest.importorskip("launch")
        pytest.importorskip("launch_ros")
        path = ROOT / "launch" / f"{name}.launch.py"
        spec = importlib.util.spec_from_file_location(f"{name}_launch_under_test", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load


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


@pytest.fixture
def context():
    """An rclpy ``Context`` of its own on this process's DDS domain (``ros_domain``)."""
    import rclpy
    from ros_domain import domain_id

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


#: trained run directories for the deployment tests (fixtures nav_run, consensus_run, run_copy)
pytest_plugins = ["deploy_runs"]


@pytest.fixture(scope="module")
def loaded_cpu():
    """Load the CPU while a module's tests run: a spinning process and a BLAS thread.

    The scheduling of every thread pool is disturbed (test_same_bits_loaded,
    test_graph_bits_loaded).
    """
    spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    stop = threading.Event()

    def blas():
        a = np.random.default_rng(0).normal(size=(300, 300))
        while not stop.is_set():
            a = np.tanh(a @ a.T / 300.0)

    t = threading.Thread(target=blas, daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join()
        spin.kill()
        spin.wait()

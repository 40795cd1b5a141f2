"""Small trained run directories for the deployment tests (trained in-process, written by
``runlog.RunRecorder`` as ``stl-pi2 train`` writes them).

A pytest plugin (``conftest.py``): the fixtures ``nav_run``, ``consensus_run`` and ``run_copy``.
"""

import shutil

import pytest

from stl_pi2_ros import load_scenario
from stl_pi2_ros.training.runlog import RunRecorder
from stl_pi2_ros.training.runner import Trainer, run

#: (scenario file, seed, iterations, samples): small but real trainings. The navigation run
#: ends at rho = 0.0594 >= rho_min = 0.05 (C = 4.45 s), a margin the unicycle check needs.
NAV = ("navigation.yaml", 0, 3, 30)
CONSENSUS = ("consensus.yaml", 0, 2, 8)


def make_run(config_dir, out, spec):
    """Train ``spec`` and write its run directory to ``out``; returns the ``TrainResult``."""
    name, seed, iterations, samples = spec
    trainer = Trainer(load_scenario(config_dir / name), seed=seed, iterations=iterations,
                      samples=samples)
    recorder = RunRecorder(out, trainer, record_every=-1)
    result = run(trainer, recorder.on_entry)
    recorder.close("finished")
    return result


@pytest.fixture(scope="session")
def nav_run(config_dir, tmp_path_factory):
    """``(run_dir, TrainResult)`` of the navigation task."""
    out = tmp_path_factory.mktemp("deploy") / "navigation-ppc-s0"
    return out, make_run(config_dir, out, NAV)


@pytest.fixture(scope="session")
def consensus_run(config_dir, tmp_path_factory):
    """``(run_dir, TrainResult)`` of the three robots."""
    out = tmp_path_factory.mktemp("deploy") / "consensus-ppc-s0"
    return out, make_run(config_dir, out, CONSENSUS)


@pytest.fixture
def run_copy(tmp_path):
    """``run_copy(run_dir)``: a copy of a run directory that a test may damage."""
    def copy(run_dir):
        dst = tmp_path / run_dir.name
        shutil.copytree(run_dir, dst)
        return dst
    return copy

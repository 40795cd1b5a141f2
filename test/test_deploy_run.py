"""Loading a run directory for deployment, and every refusal of a missing or inconsistent one."""

import json

import numpy as np
import pytest

from stl_pi2_ros.core.control_laws import LAW_PPC
from stl_pi2_ros.deploy.run import load_run
from stl_pi2_ros.errors import ConfigError


def test_loads_the_trained_policy(consensus_run):
    run_dir, result = consensus_run
    run = load_run(run_dir)
    assert run.scenario.name == "consensus" and run.status == "finished"
    assert run.law.code == LAW_PPC and run.iteration == 2
    np.testing.assert_array_equal(run.theta, result.theta)
    # k_t as the training rollout forms it: cumsum over the time axis of (B, T, m)
    np.testing.assert_array_equal(run.kff, np.cumsum(result.theta[None], axis=1)[0])
    assert run.expected["robustness"] == result.final["robustness"]


def _edit_json(path, **changes):
    d = json.loads(path.read_text())
    d.update(changes)
    path.write_text(json.dumps(d))


def _save_theta(path, **arrays):
    np.savez(path, **arrays)


@pytest.mark.parametrize("name", ["summary.json", "scenario.yaml", "theta.npz"])
def test_a_missing_file_is_named(nav_run, run_copy, name):
    d = run_copy(nav_run[0])
    (d / name).unlink()
    with pytest.raises(ConfigError, match=rf"missing {name}.*deployment reads nothing else"):
        load_run(d)


def test_a_missing_directory_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"run_dir = .*nope.*no such directory"):
        load_run(tmp_path / "nope")


def test_a_run_still_training_is_refused(nav_run, run_copy):
    d = run_copy(nav_run[0])
    _edit_json(d / "summary.json", status="running")
    with pytest.raises(ConfigError, match=r"status = 'running'.*still being trained"):
        load_run(d)


def test_another_scenario_is_refused(nav_run, run_copy):
    d = run_copy(nav_run[0])
    _edit_json(d / "summary.json", scenario="consensus")
    with pytest.raises(ConfigError, match=r"scenario = 'consensus', but scenario.yaml is "
                                          r"'navigation'"):
        load_run(d)


def test_an_edited_task_is_refused(nav_run, run_copy):
    d = run_copy(nav_run[0])
    path = d / "scenario.yaml"
    path.write_text(path.read_text().replace("radius: 1.2", "radius: 1.3"))
    with pytest.raises(ConfigError, match=r"stl = .*differs from the task of scenario.yaml"):
        load_run(d)


def test_an_invalid_scenario_is_refused_with_its_key(nav_run, run_copy):
    d = run_copy(nav_run[0])
    path = d / "scenario.yaml"
    path.write_text(path.read_text().replace("dt: 0.05", "dt: -0.05"))
    with pytest.raises(ConfigError, match=r"scenario.yaml: dt = -0.05"):
        load_run(d)


def test_theta_of_another_shape_is_refused(nav_run, run_copy):
    d = run_copy(nav_run[0])
    _save_theta(d / "theta.npz", theta=np.zeros((100, 2)), iteration=3)
    with pytest.raises(ConfigError, match=r"theta has shape \(100, 2\), expected \(T, m\) = "
                                          r"\(200, 2\)"):
        load_run(d)


def test_a_non_finite_theta_is_refused(nav_run, run_copy):
    d = run_copy(nav_run[0])
    theta = load_run(d).theta.copy()
    theta[7, 1] = np.nan
    _save_theta(d / "theta.npz", theta=theta, iteration=3)
    with pytest.raises(ConfigError, match=r"not finite at \(t, input\) \[\[7, 1\]\]"):
        load_run(d)


def test_theta_of_another_iteration_is_refused(nav_run, run_copy):
    d = run_copy(nav_run[0])
    _save_theta(d / "theta.npz", theta=load_run(d).theta, iteration=1)
    with pytest.raises(ConfigError, match=r"iteration = 1, but summary.json's final entry is "
                                          r"iteration 3"):
        load_run(d)


def test_theta_npz_without_theta_or_unreadable_is_refused(nav_run, run_copy):
    d = run_copy(nav_run[0])
    _save_theta(d / "theta.npz", cov=np.zeros(3))
    with pytest.raises(ConfigError, match=r"no array 'theta'"):
        load_run(d)
    (d / "theta.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(ConfigError, match=r"not a readable .npz file"):
        load_run(d)


def test_bad_summary_is_refused(nav_run, run_copy):
    d = run_copy(nav_run[0])
    _edit_json(d / "summary.json", base_law="pid")
    with pytest.raises(ConfigError, match=r"base_law = 'pid': expected one of"):
        load_run(d)
    (d / "summary.json").write_text("{not json")
    with pytest.raises(ConfigError, match=r"summary.json: not valid JSON"):
        load_run(d)

"""Deployment conditions: validation, the scenario section, and the start draws in the disc."""

import copy

import numpy as np
import pytest
from scipy import stats

from stl_pi2_ros import ConfigError
from stl_pi2_ros.core.conditions import Conditions, disc_offsets
from stl_pi2_ros.scenario import yaml12
from stl_pi2_ros.scenario.loader import Scenario


def test_defaults_are_nominal_and_values_are_floats():
    c = Conditions()
    assert c.nominal and c.as_dict() == {"latency": 0.0, "noise_std": 0.0, "start_offset": 0.0}
    c = Conditions(latency=0.05, noise_std=[0.1, 0, 0.2], start_offset=1)
    assert not c.nominal and c.noise_std == (0.1, 0.0, 0.2) and c.start_offset == 1.0
    assert c.as_dict()["noise_std"] == [0.1, 0.0, 0.2]
    np.testing.assert_array_equal(c.noise_per_robot(3), [0.1, 0.0, 0.2])
    np.testing.assert_array_equal(Conditions(noise_std=0.3).noise_per_robot(2), [0.3, 0.3])


@pytest.mark.parametrize("kw, key", [
    ({"latency": -0.01}, "latency"), ({"latency": "1"}, "latency"), ({"latency": True}, "latency"),
    ({"latency": float("nan")}, "latency"), ({"start_offset": -1}, "start_offset"),
    ({"noise_std": -0.1}, "noise_std"), ({"noise_std": [0.1, "a"]}, "noise_std"),
    ({"noise_std": []}, "noise_std"), ({"noise_std": float("inf")}, "noise_std")])
def test_bad_values_are_refused_on_one_line(kw, key):
    with pytest.raises(ConfigError, match=f"deployment.{key}") as e:
        Conditions(**kw)
    assert "\n" not in str(e.value)


def test_latency_steps_must_be_whole():
    assert Conditions(latency=0.05).latency_steps(0.01) == 5
    assert Conditions(latency=0.0).latency_steps(0.05) == 0
    assert Conditions(latency=0.25).latency_steps(0.05) == 5
    with pytest.raises(ConfigError, match="whole number of steps") as e:
        Conditions(latency=0.015).latency_steps(0.01)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="one per robot|3 numbers"):
        Conditions(noise_std=[0.1, 0.2]).noise_per_robot(3)


def _consensus_dict(config_dir):
    return yaml12.load_file(config_dir / "consensus.yaml")


def test_scenario_section_is_parsed_and_validated(config_dir):
    d = _consensus_dict(config_dir)
    assert Scenario.from_dict(copy.deepcopy(d)).deployment is None
    d["deployment"] = {"latency": 0.05, "noise_std": 0.1, "start_offset": 0.02}
    s = Scenario.from_dict(copy.deepcopy(d))
    assert s.deployment == Conditions(0.05, 0.1, 0.02)
    assert s.deployment.latency_steps(s.dt) == 5
    # a missing noise_std is the scenario's process noise, the others 0
    d["process_noise"] = {"std": [0.0, 0.1, 0.2]}
    d["deployment"] = {"latency": 0.01}
    s = Scenario.from_dict(copy.deepcopy(d))
    assert s.deployment == Conditions(0.01, (0.0, 0.1, 0.2), 0.0)
    for bad, match in ((
            {"latency": 0.015}, "deployment.latency = 0.015 s: expected a whole number"),
            ({"delay": 0.01}, r"deployment: unknown key\(s\) \['delay'\]"),
            ({"noise_std": [0.1, 0.1]}, "deployment.noise_std"),
            ([0.1], "deployment = \\[0.1\\]: expected a mapping"),
            ({"start_offset": "far"}, "deployment.start_offset = 'far'")):
        d["deployment"] = bad
        with pytest.raises(ConfigError, match=match) as e:
            Scenario.from_dict(copy.deepcopy(d))
        assert "\n" not in str(e.value)


def test_offsets_lie_in_the_disc_and_are_uniform_in_area():
    R0 = 0.02
    rng = np.random.default_rng(1)
    off = disc_offsets(rng, 20000, 3, R0).reshape(-1, 2)
    r2 = (off ** 2).sum(axis=1) / R0 ** 2
    assert r2.max() <= 1.0 and r2.max() > 0.999
    # uniform in area: r^2 / R0^2 ~ U(0, 1) (uniform in r would give a mean of r^2 of 1/3)
    assert stats.kstest(r2, "uniform").pvalue > 1e-3
    assert abs(r2.mean() - 0.5) < 0.01
    # and the angle is uniform (a chi-square over eight sectors)
    sector = np.floor((np.arctan2(off[:, 1], off[:, 0]) + np.pi) / (np.pi / 4)).astype(int) % 8
    assert stats.chisquare(np.bincount(sector, minlength=8)).pvalue > 1e-3
    # uniform in radius instead would fail the test: the test can fail
    r = R0 * rng.random(20000)
    assert stats.kstest((r / R0) ** 2, "uniform").pvalue < 1e-6


def test_offsets_layout_and_no_draw_without_offset():
    rng = np.random.default_rng(0)
    off = Conditions(start_offset=0.5).offsets(rng, 4, 2)
    assert off.shape == (4, 4)
    # layout [dx_1, dy_1, dx_2, dy_2]: robot 1 of run 0 from the first U and V
    rng = np.random.default_rng(0)
    U, V = rng.random((4, 2)), rng.random((4, 2))
    r, a = 0.5 * np.sqrt(U[0, 1]), 2 * np.pi * V[0, 1]
    np.testing.assert_allclose(off[0, 2:4], [r * np.cos(a), r * np.sin(a)], rtol=0, atol=1e-15)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(Conditions().offsets(rng, 3, 2), np.zeros((3, 4)))
    assert rng.random() == np.random.default_rng(0).random()      # nothing drawn


def test_noise_draw_is_the_scenario_noise_call():
    c = Conditions(noise_std=[0.1, 0.2])
    w = c.noise(np.random.default_rng(5), 3, 4, 2)
    ref = np.random.default_rng(5).standard_normal((3, 4, 4)) * np.array([0.1, 0.1, 0.2, 0.2])
    np.testing.assert_array_equal(w, ref)
    assert Conditions().noise(np.random.default_rng(5), 3, 4, 2) is None

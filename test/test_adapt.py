"""Adaptation between iterations: ESS temperature, dual lam, funnel shift; per-step updates."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import brentq

from stl_pi2_ros.core.adapt import (H_MAX, FunnelShift, dual_lam, ess, ess_temperature,
                                    normalised_costs, sample_weights, tempered_weights)
from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.core.pi2 import PI2, PI2Config, update, weights
from stl_pi2_ros.core.rollout import _rollout_kernel

costs = arrays(np.float64, st.integers(2, 40),
               elements=st.integers(-800, 800).map(lambda k: k / 8))


@settings(max_examples=100, deadline=None)
@given(costs, st.floats(1.0, 100.0), st.floats(0.5, 30.0))
def test_tempered_weights_of_normalised_costs_are_pi2_weights(J, elite, h):
    w = tempered_weights(normalised_costs(J, elite), h)
    np.testing.assert_allclose(w, weights(J, h=h, elite=elite), rtol=1e-12, atol=1e-300)


def test_per_step_weights_are_the_weights_of_each_column():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(12, 5))
    J[3, 2] = np.nan
    J[:, 4] = 1.0                                       # all equal: uniform
    with pytest.warns(RuntimeWarning, match=r"\[3\]"):
        w = tempered_weights(normalised_costs(J, 50.0), 10.0)
    for t in range(5):
        with np.errstate(all="ignore"), pytest.warns() if t == 2 else _nothing():
            ref = weights(J[:, t], h=10.0, elite=50.0)
        np.testing.assert_allclose(w[:, t], ref, rtol=1e-12)
    assert w[3, 2] == 0.0


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def _ess_reference(Jbar, h):
    """ESS of exp(-h Jbar) weights, as an explicit loop."""
    e = [math.exp(-h * j) for j in Jbar]
    s = sum(e)
    return 1.0 / sum((v / s) ** 2 for v in e)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.integers(3, 40), elements=st.floats(0.0, 20.0)),
       st.floats(0.05, 0.95))
def test_ess_temperature_is_the_root_of_ess_minus_target(Jbar, share):
    Jbar = Jbar - Jbar.min()
    N = len(Jbar)
    target = max(1.0, share * N)
    h = ess_temperature(Jbar, target)
    if _ess_reference(Jbar, 0.0) <= target:
        assert h == 0.0
    elif _ess_reference(Jbar, H_MAX) >= target:
        assert h == H_MAX
    else:
        root = brentq(lambda v: _ess_reference(Jbar, v) - target, 0.0, H_MAX, xtol=1e-12,
                      rtol=1e-12)
        assert h == pytest.approx(root, rel=1e-6, abs=1e-9)
        assert float(ess(tempered_weights(Jbar, h))) == pytest.approx(target, rel=1e-6)


def test_ess_temperature_per_column_and_its_ends():
    rng = np.random.default_rng(3)
    Jbar = rng.uniform(0, 3, size=(50, 4))
    Jbar -= Jbar.min(axis=0)
    h = ess_temperature(Jbar, 10.0)
    assert h.shape == (4,)
    for t in range(4):
        assert h[t] == pytest.approx(ess_temperature(Jbar[:, t], 10.0), rel=1e-12)
        assert float(ess(tempered_weights(Jbar[:, t], h[t]))) == pytest.approx(10.0, rel=1e-6)
    assert ess_temperature(np.zeros(8), 4.0) == H_MAX          # all tied: any h keeps ESS 8
    assert ess_temperature(np.array([0.0, 1.0, 2.0]), 3.0) == 0.0


def test_sample_weights_with_the_ess_temperature_hold_the_target():
    cfg = PI2Config(temperature="ess", ess_target=0.25)
    J = np.random.default_rng(4).gamma(2.0, size=40)
    w, h = sample_weights(J, cfg)
    assert float(ess(w)) == pytest.approx(10.0, rel=1e-6)
    np.testing.assert_allclose(w, weights(J, h=h, elite=cfg.elite), rtol=1e-10)


@pytest.mark.parametrize("rho, margin, expected", [
    (-0.5, 0.0, 100.0 * math.exp(0.5)),          # violated: a full step up
    (0.03, 0.0, 100.0 * math.exp(-0.5)),         # met: a full step down
    (0.02, 0.0, 100.0),                          # on the constraint: unchanged
    (0.02, 0.01, 100.0 * math.exp(0.5)),         # target 0.03: (0.03 - 0.02) / 0.01 = 1
    (0.025, 0.01, 100.0 * math.exp(0.25)),       # half way to the target: half a step
    (0.035, 0.01, 100.0 * math.exp(-0.25)),
    (0.9, 0.01, 100.0 * math.exp(-0.5)),         # far above: clipped to a full step down
    (math.nan, 0.0, 100.0 * math.exp(0.5)),      # NaN robustness pushes up
    (-math.inf, 0.01, 100.0 * math.exp(0.5)),
])
def test_dual_lam_follows_its_formula(rho, margin, expected):
    got = dual_lam(100.0, rho, 0.02, step=0.5, lam_min=0.01, lam_max=1e8, margin=margin)
    assert got == pytest.approx(expected, rel=1e-14)


def test_dual_lam_is_held_within_its_bounds():
    assert dual_lam(1e8, -1.0, 0.02, step=0.5, lam_min=0.01, lam_max=1e8) == 1e8
    assert dual_lam(0.011, 1.0, 0.02, step=0.5, lam_min=0.01, lam_max=1e8) == 0.01


def test_update_with_per_step_weights_is_the_update_of_each_step():
    rng = np.random.default_rng(5)
    samples = rng.normal(size=(6, 4, 2))
    w = rng.uniform(size=(6, 4))
    w /= w.sum(axis=0)
    cov_min = 0.1 * np.eye(2)
    for center in (None, rng.normal(size=(4, 2))):
        theta, cov = update(samples, w, center, cov_min)
        for t in range(4):
            c = None if center is None else center[t:t + 1]
            th_t, cov_t = update(samples[:, t:t + 1], w[:, t], c, cov_min)
            np.testing.assert_allclose(theta[t], th_t[0], rtol=1e-13)
            np.testing.assert_allclose(cov[t], cov_t[0], rtol=1e-13)
    # the same weights at every step are the trajectory update
    w1 = w[:, 0]
    a = update(samples, np.repeat(w1[:, None], 4, axis=1), None, cov_min)
    b = update(samples, w1, None, cov_min)
    np.testing.assert_allclose(a[0], b[0], rtol=1e-13)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-13)


def test_pi2_tells_per_step_objectives():
    cfg = PI2Config(iterations=2, samples=5, weighting="per_step")
    pi2 = PI2(np.zeros((3, 2)), cfg, np.random.default_rng(0))
    samples = pi2.ask()
    J = np.random.default_rng(1).normal(size=(5, 3))
    w = pi2.tell(samples, J)
    assert w.shape == (5, 3)
    np.testing.assert_allclose(pi2.theta, np.einsum("nt,ntm->tm", w, samples), rtol=1e-13)
    with pytest.raises(ValueError, match="J"):
        pi2.tell(samples, np.zeros((5, 4)))


def test_funnel_shift_moves_both_edges_and_keeps_the_kernels(consensus):
    s = consensus
    fs = FunnelShift(s, step=0.1, max_shift=0.25)
    x, u = s.rollout()
    n_sig = len(_rollout_kernel.signatures)
    sub = np.array([0.05, -1.0, 0.02, 0.03, 0.5, 0.5, -0.2])        # subtasks 1, 3-6 met
    s2 = fs.update(s, sub, s.rho_min)
    assert s2 is not s and s2.task is s.task
    np.testing.assert_allclose(fs.shift, [0.1, 0.0, 0.1, 0.1, 0.1, 0.1, 0.0])
    width = np.array([st.funnel.rho_max - st.funnel.gamma_inf for st in s.subtasks])
    delta = fs.shift * width
    np.testing.assert_allclose(s2.model.rho_max, s.model.rho_max - delta, rtol=1e-14)
    np.testing.assert_allclose(s2.model.gamma, s.model.gamma - delta, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(s2.model.tparams, s.model.tparams)
    x2, _ = s2.rollout()
    assert len(_rollout_kernel.signatures) == n_sig           # no new compilation
    assert not np.array_equal(x, x2)
    # clipped at funnel_max and at 0; no change gives the same scenario back
    for _ in range(5):
        s2 = fs.update(s2, sub, s.rho_min)
    np.testing.assert_allclose(fs.shift, [0.25, 0, 0.25, 0.25, 0.25, 0.25, 0])
    assert fs.update(s2, sub, s.rho_min) is s2


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.floats(-1, 1), min_size=2, max_size=2), min_size=1, max_size=30),
       st.floats(0.01, 1.0), st.floats(0.0, 5.0))
def test_shifted_funnels_stay_valid(navigation, history, step, max_shift):
    fs = FunnelShift(navigation, step=step, max_shift=max_shift)
    s = navigation
    for sub in history:
        s = fs.update(s, np.array(sub), s.rho_min)
        assert np.all((fs.shift >= 0) & (fs.shift <= max_shift))
        for st_, base in zip(s.subtasks, navigation.subtasks):
            f = st_.funnel
            assert f.rho_max > f.gamma_0 and f.rho_max > f.gamma_inf
            assert f.rho_max - f.gamma_inf == pytest.approx(
                base.funnel.rho_max - base.funnel.gamma_inf, rel=1e-12)
            assert st_.transform is base.transform


@pytest.mark.parametrize("kw, key", [
    ({"weighting": "step"}, "weighting"), ({"temperature": "auto"}, "temperature"),
    ({"ess_target": 0.0}, "ess_target"), ({"ess_target": 1.5}, "ess_target"),
    ({"lam_schedule": "exp"}, "lam_schedule"), ({"lam_step": -1.0}, "lam_step"),
    ({"lam_min": 0.0}, "lam_min"), ({"lam_max": 1e-3}, "lam_max"),
    ({"lam_margin": -0.1}, "lam_margin"), ({"funnel_adapt": "on"}, "funnel_adapt"),
    ({"funnel_step": 0.0}, "funnel_step"), ({"funnel_max": -1.0}, "funnel_max"),
])
def test_new_settings_are_validated(kw, key):
    with pytest.raises(ConfigError, match=f"pi2.{key}"):
        PI2Config(**kw)


def test_scenario_file_takes_the_new_settings(config_dir):
    from stl_pi2_ros import Scenario
    from stl_pi2_ros.scenario import yaml12

    d = yaml12.load_file(config_dir / "navigation.yaml")
    d["pi2"].update(weighting="per_step", temperature="ess", ess_target=0.3,
                    funnel_adapt="shift", funnel_step=0.1, funnel_max=0.4)
    d["pi2"]["lam"] = {"schedule": "dual", "start": 5.0, "step": 0.3, "min": 1.0, "max": 1e6,
                       "margin": 0.001}
    c = Scenario.from_dict(d).pi2
    assert (c.weighting, c.temperature, c.ess_target, c.funnel_adapt, c.funnel_step,
            c.funnel_max) == ("per_step", "ess", 0.3, "shift", 0.1, 0.4)
    assert (c.lam_schedule, c.lam_start, c.lam_step, c.lam_min, c.lam_max, c.lam_margin) == \
        ("dual", 5.0, 0.3, 1.0, 1e6, 0.001)
    d["pi2"]["lam"]["stride"] = 1
    with pytest.raises(ConfigError, match="pi2.lam"):
        Scenario.from_dict(d)

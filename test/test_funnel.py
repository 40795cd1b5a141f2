"""Funnels and the linear-exponential transform S."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.core.funnel import Funnel, Transform


def test_gamma_rises_linearly_then_holds():
    f = Funnel(rho_max=0.1, gamma_0=-4.0, gamma_inf=0.02, t_c=7.0)
    np.testing.assert_allclose(f.gamma([0.0, 3.5, 7.0, 9.0]), [-4.0, -1.99, 0.02, 0.02])
    assert f.gamma(0.0).shape == ()
    # xi = 1 on the lower edge, 0 on the upper edge
    assert f.xi(f.gamma(2.0), 2.0) == pytest.approx(1.0)
    assert f.xi(0.1, 2.0) == pytest.approx(0.0)


@pytest.mark.parametrize("kw, msg", [
    (dict(rho_max=0.0, gamma_0=0.1, gamma_inf=-1.0, t_c=1.0), "rho_max"),
    (dict(rho_max=1.0, gamma_0=0.0, gamma_inf=0.0, t_c=0.0), "t_c"),
    (dict(rho_max=math.nan, gamma_0=0.0, gamma_inf=0.0, t_c=1.0), "rho_max"),
])
def test_funnel_rejects_bad_values(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        Funnel(**kw)


def test_transform_paper_example_conditions():
    S = Transform(beta=0.2, B=2.0, xi_c=0.6)       # the paper's Fig. 2
    assert S(0.0) == 0.0
    assert S(0.6) == pytest.approx(0.2, abs=1e-12)
    assert S(1.0) == pytest.approx(2.0, abs=1e-12)
    # continuous derivative beta / xi_c at xi_c, from both sides
    h = 1e-7
    assert (S(0.6 + h) - S(0.6)) / h == pytest.approx(0.2 / 0.6, rel=1e-5)
    assert (S(0.6) - S(0.6 - h)) / h == pytest.approx(0.2 / 0.6, rel=1e-5)
    # outside [0, 1]: 0 below, held at B above (docs/decisions.md §4, §12)
    assert S(-3.0) == 0.0
    assert S(1.5) == pytest.approx(2.0) and S(1e6) == pytest.approx(2.0)
    # the closed forms of alpha and m
    assert S.alpha == pytest.approx(0.2 / (0.6 * S.kappa * math.exp(0.6 * S.kappa)))
    assert S.m == pytest.approx(0.2 - S.alpha * math.expm1(0.6 * S.kappa))


@settings(max_examples=200, deadline=None)
@given(st.floats(0.01, 5.0), st.floats(0.05, 0.95), st.floats(1.01, 50.0))
def test_transform_conditions_hold_for_feasible_parameters(beta, xi_c, ratio):
    B = ratio * beta / xi_c
    S = Transform(beta=beta, B=B, xi_c=xi_c)
    assert S.kappa > 0 and S.alpha > 0
    assert S(xi_c) == pytest.approx(beta, rel=1e-9)
    assert S(1.0) == pytest.approx(B, rel=1e-9)
    slope = S.alpha * S.kappa * math.exp(S.kappa * xi_c)
    assert slope == pytest.approx(beta / xi_c, rel=1e-9)
    xs = np.linspace(-0.5, 1.5, 401)
    v = S(xs)
    assert np.all(np.isfinite(v)) and np.all(np.diff(v) >= -1e-12)     # monotone, finite


@pytest.mark.parametrize("beta, B, xi_c", [(2.0, 4.0, 0.5), (1.0, 0.5, 0.5), (0.2, 0.25, 0.8)])
def test_infeasible_transform_rejected(beta, B, xi_c):
    with pytest.raises(ConfigError, match="beta / xi_c"):
        Transform(beta=beta, B=B, xi_c=xi_c)


@pytest.mark.parametrize("kw", [dict(beta=0.0, B=1.0, xi_c=0.5), dict(beta=1.0, B=9.0, xi_c=1.0)])
def test_transform_rejects_out_of_range(kw):
    with pytest.raises(ConfigError):
        Transform(**kw)


def test_transform_edge_cases_are_config_errors():
    with pytest.raises(ConfigError, match="too close"):
        Transform(beta=1.0, B=2.0 * (1 + 1e-15), xi_c=0.5)
    with pytest.raises(ConfigError, match="too large"):
        Transform(beta=1.0, B=1e300, xi_c=0.5)
    assert np.isnan(Transform(beta=0.2, B=2.0, xi_c=0.6)(np.nan))

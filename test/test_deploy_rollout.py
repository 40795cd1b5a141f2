"""The fused rollout under deployment conditions against the plain step loop, and bit equality
with the nominal rollout when there are none.
"""

import numpy as np
import pytest

import reference_deployment
from stl_pi2_ros.core.control_laws import LAW_LIN, LAW_PPC
from stl_pi2_ros.errors import ShapeError


def _inputs(s, B, seed):
    rng = np.random.default_rng(seed)
    kff = np.cumsum(rng.normal(scale=0.01, size=(B, s.T, s.m)), axis=1)
    noise = rng.normal(scale=0.1, size=(B, s.T, s.n))
    x0 = s.x0 + rng.uniform(-0.02, 0.02, size=(B, s.n))
    return kff, noise, x0


@pytest.mark.parametrize("delay", [1, 2, 5])
def test_latency_rollout_equals_the_step_loop_bitwise(consensus, delay):
    s, m = consensus, consensus.model
    kff, noise, x0 = _inputs(s, 4, delay)
    x, u = m.rollout(kff, noise, LAW_PPC, x0=x0, latency=delay)
    xr, ur = reference_deployment.rollout(m, kff, noise, x0, delay, LAW_PPC)
    np.testing.assert_array_equal(x, xr)
    np.testing.assert_array_equal(u, ur)
    # the latency matters: the commands differ from those of the current state from step d on
    x0_, u0 = m.rollout(kff, noise, LAW_PPC, x0=x0)
    np.testing.assert_array_equal(u0[:, 0], u[:, 0])        # step 0 sees x_0 either way
    assert np.any(u0[:, delay] != u[:, delay])


def test_latency_commands_use_the_start_before_d_steps(navigation):
    """Steps 0..d act on x_0 (LIN: u_t = -K x_0 + k_t), step d + 1 on x_1: an off-by-one
    shows (steps 0..d-1 have no state d steps back and use the start; step d's is x_0).
    """
    s, m = navigation, navigation.model
    d = 3
    kff = np.zeros((1, s.T, s.m))
    x, u = m.rollout(kff, None, LAW_LIN, 0.1, latency=d)
    for t in range(d + 1):
        np.testing.assert_array_equal(u[0, t], m.commands(
            x[0, :1], t, kff[0, :1], LAW_LIN, 0.1)[0])
        np.testing.assert_allclose(u[0, t], -0.1 * s.x0, rtol=1e-15)
    np.testing.assert_allclose(u[0, d + 1], -0.1 * x[0, 1], rtol=1e-15)
    np.testing.assert_allclose(u[0, d + 4], -0.1 * x[0, 4], rtol=1e-15)
    assert np.all(u[0, d + 1] != u[0, d])


def test_per_run_starts_and_lin_law(navigation):
    s, m = navigation, navigation.model
    kff, noise, x0 = _inputs(s, 3, 9)
    x, u = m.rollout(kff, noise, LAW_LIN, 0.5, x0=x0, latency=2)
    xr, ur = reference_deployment.rollout(m, kff, noise, x0, 2, LAW_LIN, 0.5)
    np.testing.assert_array_equal(x, xr)
    np.testing.assert_array_equal(x[:, 0], x0)


def test_no_conditions_is_todays_rollout_bitwise(consensus):
    s, m = consensus, consensus.model
    kff, noise, _ = _inputs(s, 5, 3)
    x1, u1 = m.rollout(kff, noise, LAW_PPC)
    x2, u2 = m.rollout(kff, noise, LAW_PPC, x0=np.broadcast_to(s.x0, (5, s.n)), latency=0)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(u1, u2)


def test_bad_starts_and_latency_are_refused(consensus):
    m = consensus.model
    kff = np.zeros((2, consensus.T, consensus.m))
    with pytest.raises(ShapeError, match="starts x0"):
        m.rollout(kff, None, LAW_PPC, x0=np.zeros((3, consensus.n)))
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="latency"):
            m.rollout(kff, None, LAW_PPC, latency=bad)

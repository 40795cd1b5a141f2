"""The compiled rollout against loop-based reference code, and its bit-level consistency."""

import numpy as np
import pytest

import reference
from stl_pi2_ros.core.control_laws import LAW_LIN, LAW_NONE, LAW_PPC
from stl_pi2_ros.training.runner import noise_rng


@pytest.mark.parametrize("law", ["ppc", "lin", "none"])
def test_fused_rollout_matches_loop_reference(consensus, law):
    rng = np.random.default_rng(5)
    theta = rng.normal(scale=0.01, size=(consensus.T, consensus.m))
    noise = rng.normal(scale=0.2, size=(consensus.T, consensus.n))
    steps = 60
    code = {"ppc": LAW_PPC, "lin": LAW_LIN, "none": LAW_NONE}[law]
    x, u = consensus.model.rollout(np.cumsum(theta, 0)[None], noise[None], code)
    xr, ur = reference.rollout(consensus, theta, law, noise, steps=steps)
    np.testing.assert_allclose(x[0, :steps + 1], xr, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u[0, :steps], ur, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_full_horizon_matches_reference_within_closed_loop_tolerance(consensus):
    # docs/decisions.md §14: summation order differences grow to ~1e-3 over 1000 steps
    x, u = consensus.rollout()
    xr, ur = reference.rollout(consensus, np.zeros((consensus.T, consensus.m)))
    np.testing.assert_allclose(x[0], xr, atol=2e-2)
    assert abs(float(consensus.task.robustness(x[0]) - consensus.task.robustness(xr))) < 1e-2


def test_stepwise_entry_points_reproduce_the_fused_rollout_bitwise(consensus):
    """The node graph (per-robot commands, then integrate) gives the runner's exact bits."""
    rng = np.random.default_rng(6)
    B = 5
    kff = np.cumsum(rng.normal(scale=0.01, size=(B, consensus.T, consensus.m)), axis=1)
    noise = rng.normal(scale=0.2, size=(B, consensus.T, consensus.n))
    x_fused, u_fused = consensus.model.rollout(kff, noise, LAW_PPC)
    m = consensus.model
    x = np.empty_like(x_fused)
    x[:, 0] = consensus.x0
    for t in range(consensus.T):
        u = np.concatenate([m.commands(x[:, t], t, kff[:, t], LAW_PPC, robots=(r, r + 1))
                            for r in range(consensus.R)], axis=1)
        np.testing.assert_array_equal(u, u_fused[:, t])
        x[:, t + 1] = m.integrate(x[:, t], u, noise[:, t])
    np.testing.assert_array_equal(x, x_fused)


def test_cumulative_feedforward_equals_cumsum_bitwise(consensus):
    """The kernel's running sum of theta is np.cumsum's, so no (B, T, n) feedforward is needed."""
    rng = np.random.default_rng(11)
    theta = rng.normal(scale=0.01, size=(3, consensus.T, consensus.m))
    theta[0, :5] = -0.0                         # signed zeros: np.cumsum keeps k_0 = -0.0
    noise = rng.normal(scale=0.2, size=theta.shape)
    x1, u1 = consensus.model.rollout(np.cumsum(theta, axis=1), noise, LAW_PPC)
    x2, u2 = consensus.model.rollout(theta, noise, LAW_PPC, cumulative=True)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(np.signbit(u1), np.signbit(u2))


@pytest.mark.parametrize("threads", [1, 2])
def test_any_cut_of_the_batch_into_blocks_gives_the_same_bits(consensus, threads, monkeypatch):
    """Columns never mix: blocks of 1, 7 or all rollouts (vector lanes or not) agree exactly."""
    import numba

    from stl_pi2_ros.core import rollout as ro

    rng = np.random.default_rng(12)
    kff = np.cumsum(rng.normal(scale=0.05, size=(13, consensus.T, consensus.m)), axis=1)
    before = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        runs = []
        for blocks in (1, 2, 13):
            monkeypatch.setattr(ro, "_chunks", lambda B, k=blocks: k)
            runs.append(consensus.model.rollout(kff, None, LAW_PPC))
    finally:
        numba.set_num_threads(before)
    for x, u in runs[1:]:
        np.testing.assert_array_equal(x, runs[0][0])
        np.testing.assert_array_equal(u, runs[0][1])


def test_non_finite_states_follow_the_scalar_rules(consensus):
    """NaN and inf in the state: the vectorised law keeps the per-state semantics (a subtask
    with eps = 0 adds nothing even where its gradient is NaN; NaN stays NaN).
    """
    m = consensus.model
    x = np.tile(consensus.x0, (4, 1))
    x[1, 0] = np.nan
    x[2, 0] = np.inf
    x[3, 2:4] = 1e308
    u = m.commands(x, 5, np.zeros_like(x), LAW_PPC)
    for b in range(4):
        one = m.commands(x[b:b + 1], 5, np.zeros((1, m.n)), LAW_PPC)
        np.testing.assert_array_equal(u[b:b + 1], one)
    ref = reference.saturate(reference.ppc_law(consensus, x[0], 5), consensus.input_bound)
    np.testing.assert_allclose(u[0], ref, rtol=0, atol=1e-12)
    assert np.isnan(u[1, :2]).all()


def test_batch_rows_are_independent(consensus):
    rng = np.random.default_rng(7)
    kff = np.cumsum(rng.normal(scale=0.01, size=(4, consensus.T, consensus.m)), axis=1)
    xb, ub = consensus.model.rollout(kff, None, LAW_PPC)
    for b in range(4):
        x1, u1 = consensus.model.rollout(kff[b:b + 1], None, LAW_PPC)
        np.testing.assert_array_equal(x1[0], xb[b])


def test_input_bound_holds_everywhere(consensus):
    rng = np.random.default_rng(8)
    theta = rng.normal(scale=0.2, size=(3, consensus.T, consensus.m))
    x, u = consensus.rollout(theta)
    speed = np.hypot(u[..., 0::2], u[..., 1::2])
    assert speed.max() <= 1.0 + 1e-12
    assert x.shape == (3, consensus.T + 1, consensus.n) and u.shape == (3,
                                                                        consensus.T, consensus.m)


def test_base_law_alone_calibration_point(consensus):
    """docs/decisions.md §12: this package gives rho = -2.376, C = 4.951 (paper: -2.39, 4.87)."""
    x, u = consensus.rollout()
    assert float(consensus.task.robustness(x)[0]) == pytest.approx(-2.376, abs=1e-3)
    assert float(consensus.cost(x, u)[0]) == pytest.approx(4.951, abs=1e-3)


def test_rollout_rng_and_shapes(navigation_noisy):
    s = navigation_noisy
    x1, _ = s.rollout(batch=3, rng=np.random.default_rng(1))
    x2, _ = s.rollout(batch=3, rng=np.random.default_rng(1))
    x3, _ = s.rollout(batch=3)
    np.testing.assert_array_equal(x1, x2)
    assert not np.allclose(x1, x3)
    assert np.allclose(x3[0], x3[1])       # no rng: no noise
    # per-step spread of the noise: dt * std per step (velocity noise)
    w = s.noise(2000, noise_rng(0, 1))
    assert w.std() == pytest.approx(0.2, rel=0.02)


def test_rollout_shape_errors(consensus):
    from stl_pi2_ros.errors import ShapeError
    with pytest.raises(ShapeError):
        consensus.rollout(np.zeros((5, 6)))
    with pytest.raises(ShapeError):
        consensus.model.rollout(np.zeros((2, consensus.T, 4)), None, LAW_PPC)

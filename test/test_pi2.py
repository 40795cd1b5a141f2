"""PI^2: weights, the update by hand, Nesterov, covariance adaptation, determinism."""

import math
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from stl_pi2_ros.core import pi2 as pi2_module
from stl_pi2_ros.errors import ConfigError, ShapeError
from stl_pi2_ros.core.pi2 import (PI2, Exploration, PI2Config, nesterov_alpha, penalty, update,
                                  update_reference, weights)


def test_update_by_hand_on_three_rollouts():
    J = np.array([1.0, 2.0, 3.0])
    # elite 50 %: J_eps = median = 2, so Jbar = 10 (J - 1) / (2 - 1) = [0, 10, 20]
    w = weights(J, h=10.0, elite=50.0)
    e = np.array([1.0, math.exp(-10), math.exp(-20)])
    np.testing.assert_allclose(w, e / e.sum(), rtol=1e-14)
    samples = np.array([0.0, 1.0, 2.0]).reshape(3, 1, 1)       # N = 3, T = 1, m = 1
    theta, cov = update(samples, w, None, np.array([[0.5]]))
    mean = (0 * e[0] + 1 * e[1] + 2 * e[2]) / e.sum()
    assert theta[0, 0] == pytest.approx(mean, rel=1e-14)
    var = sum(wi * (s - mean) ** 2 for wi, s in zip(e / e.sum(), [0.0, 1.0, 2.0]))
    assert cov[0, 0, 0] == pytest.approx(0.5 + var, rel=1e-12)
    # centred on the old mean 1.0 instead
    _, cov_old = update(samples, w, np.array([[1.0]]), np.array([[0.5]]))
    var_old = sum(wi * (s - 1.0) ** 2 for wi, s in zip(e / e.sum(), [0.0, 1.0, 2.0]))
    assert cov_old[0, 0, 0] == pytest.approx(0.5 + var_old, rel=1e-12)


def test_best_sample_gets_the_largest_weight():
    J = np.array([5.0, 1.0, 3.0, 9.0])
    w = weights(J)
    assert np.argmax(w) == 1 and np.argmin(w) == 3
    assert w.sum() == pytest.approx(1.0)


# costs on a grid of 1/8 so that a shift is exact in floating point
costs = arrays(np.float64, st.integers(2, 30),
               elements=st.integers(-8000, 8000).map(lambda k: k / 8))


@settings(max_examples=200, deadline=None)
@given(costs, st.integers(-10000, 10000).map(float), st.sampled_from([0.25, 0.5, 2.0, 64.0]),
       st.floats(1.0, 100.0))
def test_weights_invariant_to_shift_and_scale(J, c, a, elite):
    w = weights(J, elite=elite)
    np.testing.assert_allclose(weights(J + c, elite=elite), w, atol=1e-9)
    np.testing.assert_allclose(weights(a * J, elite=elite), w, atol=1e-9)
    assert np.all(w >= 0) and w.sum() == pytest.approx(1.0)


def test_ties_at_the_minimum_and_all_equal():
    # 80 % of the samples tie at the minimum: J_eps == J_min, fall back to J_max - J_min
    J = np.array([1.0] * 8 + [2.0, 3.0])
    w = weights(J, h=10.0, elite=50.0)
    e = np.exp(-10 * (J - 1.0) / 2.0)
    np.testing.assert_allclose(w, e / e.sum())
    np.testing.assert_allclose(weights(np.full(5, 4.2)), np.full(5, 0.2))


def test_nan_policy():
    J = np.array([1.0, np.nan, 3.0, np.inf])
    with pytest.warns(RuntimeWarning, match=r"\[1, 3\]"):
        w = weights(J)
    assert w[1] == 0 and w[3] == 0 and w.sum() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="NaN"):
        weights(np.array([np.nan, np.nan]))


def test_penalty():
    assert penalty(0.06, 0.05, 100.0) == 0.0
    assert penalty(0.05, 0.05, 100.0) == 0.0
    assert penalty(-0.95, 0.05, 2.0) == pytest.approx(2.0)        # 2 * 1^3
    assert penalty(-0.15, 0.05, 10.0) == pytest.approx(10.0 * 0.2 ** 3)
    np.testing.assert_allclose(penalty(np.array([0.0, 1.0]), 0.5, 8.0), [1.0, 0.0])


def test_lam_schedules():
    c = PI2Config(iterations=5, lam_start=2.0, lam_end=2000.0)
    np.testing.assert_allclose(c.lam_values(), 2.0 * 10.0 ** (np.arange(5) * 3 / 4))
    c = PI2Config(iterations=3, lam_schedule="linear", lam_start=2.0, lam_end=50000.0)
    np.testing.assert_allclose(c.lam_values(), [2.0, 25001.0, 50000.0])


def test_nesterov_sequence_and_point():
    assert nesterov_alpha(1.0) == pytest.approx((1 + math.sqrt(5)) / 2)
    cfg = PI2Config(iterations=3, samples=2, cov_init=1e-2, cov_min=0.0, nesterov=True)
    opt = PI2(np.zeros((1, 1)), cfg, np.random.default_rng(0))
    s1 = np.array([1.0, 3.0]).reshape(2, 1, 1)
    # equal costs: mean 2, alpha 1 -> no momentum
    opt.tell(s1, np.array([0.0, 0.0]))
    assert opt.theta[0, 0] == pytest.approx(2.0) and opt.theta_hat[0, 0] == pytest.approx(2.0)
    a1 = opt.alpha
    s2 = np.array([4.0, 6.0]).reshape(2, 1, 1)
    opt.tell(s2, np.array([0.0, 0.0]))                   # mean 5
    a2 = nesterov_alpha(a1)
    assert opt.theta_hat[0, 0] == pytest.approx(5.0 + (a1 - 1) * (5.0 - 2.0) / a2)
    off = PI2(np.zeros((1, 1)), PI2Config(iterations=3, samples=2, nesterov=False),
              np.random.default_rng(0))
    off.tell(s1, np.zeros(2))
    off.tell(s2, np.zeros(2))
    assert off.theta_hat[0, 0] == off.theta[0, 0] == pytest.approx(5.0)


def test_samples_use_the_current_covariance():
    cfg = PI2Config(iterations=2, samples=20000, cov_init=1.0, cov_min=0.0, nesterov=False)
    opt = PI2(np.zeros((1, 2)), cfg, np.random.default_rng(1))
    opt.cov = np.array([[[0.04, 0.01], [0.01, 0.09]]])
    s = opt.ask()
    np.testing.assert_allclose(np.cov(s[:, 0].T), opt.cov[0], atol=4e-3)
    assert s.shape == (20000, 1, 2)


def test_pi2_is_deterministic_for_a_seed():
    cfg = PI2Config(iterations=3, samples=10)

    def run(seed):
        opt = PI2(np.zeros((4, 2)), cfg, np.random.default_rng(seed))
        out = []
        while not opt.done:
            s = opt.ask()
            opt.tell(s, np.sum(s ** 2, axis=(1, 2)))
            out.append(opt.theta.copy())
        return np.array(out)
    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_pi2_minimises_a_quadratic():
    cfg = PI2Config(iterations=40, samples=30, cov_init=1.0, cov_min=1e-6, elite=50.0,
                    nesterov=False)
    opt = PI2(np.zeros((1, 2)), cfg, np.random.default_rng(2))
    target = np.array([1.5, -0.5])
    while not opt.done:
        s = opt.ask()
        opt.tell(s, np.sum((s[:, 0] - target) ** 2, axis=1))
    np.testing.assert_allclose(opt.theta[0], target, atol=0.05)


@pytest.mark.parametrize("kw, key", [
    (dict(iterations=0), "iterations"), (dict(samples=1), "samples"), (dict(elite=0.0), "elite"),
    (dict(cov_init=-1.0), "cov_init"), (dict(lam_schedule="exp"), "lam_schedule"),
    (dict(cov_center="mid"), "cov_center"), (dict(nesterov="yes"), "nesterov"),
])
def test_config_validation(kw, key):
    with pytest.raises(ConfigError, match=f"pi2.{key}"):
        PI2Config(**kw)
    with pytest.raises(ConfigError, match="unknown PI2 setting"):
        PI2Config().with_overrides(itterations=3)


def test_restart_resets_the_momentum():
    cfg = PI2Config(iterations=4, samples=2, nesterov=True)
    opt = PI2(np.zeros((1, 1)), cfg, np.random.default_rng(0))
    opt.tell(np.array([1.0, 3.0]).reshape(2, 1, 1), np.zeros(2))
    opt.tell(np.array([4.0, 6.0]).reshape(2, 1, 1), np.zeros(2))
    assert opt.theta_hat[0, 0] != opt.theta[0, 0]
    opt.tell(np.array([7.0, 9.0]).reshape(2, 1, 1), np.zeros(2), restart=True)
    assert opt.alpha == pytest.approx(nesterov_alpha(1.0))
    assert opt.theta_hat[0, 0] == opt.theta[0, 0] == pytest.approx(8.0)   # no momentum added
    assert opt.restarts == 1


def test_sampling_with_the_initial_covariance_ignores_the_adaptation():
    cfg = PI2Config(iterations=2, samples=20000, cov_init=0.04, cov_min=0.0, nesterov=False,
                    sample_cov="initial")
    opt = PI2(np.zeros((1, 2)), cfg, np.random.default_rng(1))
    opt.cov = np.array([[[1.0, 0.5], [0.5, 2.0]]])           # adapted, but not used
    s = opt.ask()
    np.testing.assert_allclose(np.cov(s[:, 0].T), 0.04 * np.eye(2), atol=3e-3)


# --- cov_structure: per_robot (one exploration block per robot) --------------------------------

def _robot_blocks(T=5, R=3, seed=0, **kw):
    from stl_pi2_ros.training.runner import sampler_rng
    cfg = PI2Config(iterations=4, samples=12, cov_init=1e-2, cov_min=1e-4,
                    cov_structure="per_robot", **kw)
    groups = [[2 * r, 2 * r + 1] for r in range(R)]
    return cfg, groups, PI2(np.zeros((T, 2 * R)), cfg, [sampler_rng(seed, r) for r in range(R)],
                            groups=groups)


@pytest.mark.parametrize("nesterov", [False, True])
def test_per_robot_mean_update_equals_the_full_one_given_the_same_samples(nesterov):
    """The decentralised update: same samples and costs give the same theta as the full PI2,
    and each robot's covariance block is the corresponding diagonal block of the full one.
    """
    cfg, groups, blocks = _robot_blocks(nesterov=nesterov)
    full = PI2(np.zeros(blocks.shape), replace(cfg, cov_structure="full"),
               np.random.default_rng(9))
    rng = np.random.default_rng(5)
    for _ in range(3):
        s = blocks.ask()
        J = np.sum((s - 0.3) ** 2, axis=(1, 2)) + rng.uniform(0, 0.1, s.shape[0])
        w_b = blocks.tell(s, J)
        w_f = full.tell(s, J)
        np.testing.assert_array_equal(w_b, w_f)
        np.testing.assert_allclose(blocks.theta, full.theta, rtol=0, atol=1e-15)
        np.testing.assert_allclose(blocks.theta_hat, full.theta_hat, rtol=0, atol=1e-15)
        for g in groups:
            np.testing.assert_allclose(blocks.cov[:, g][:, :, g], full.cov[:, g][:, :, g],
                                       rtol=0, atol=1e-15)
        off = np.ones(blocks.cov.shape[1:], bool)
        for g in groups:
            off[np.ix_(g, g)] = False
        assert np.all(blocks.cov[:, off] == 0.0) and np.any(full.cov[:, off] != 0.0)


def test_a_robot_owning_its_block_follows_the_central_per_robot_pi2():
    """What a controller does: its own Exploration, its own stream, only the weights."""
    from stl_pi2_ros.core.pi2 import Exploration
    from stl_pi2_ros.training.runner import sampler_rng
    cfg, groups, central = _robot_blocks(nesterov=True)
    robot = [Exploration(np.zeros((5, 2)), cfg, sampler_rng(0, r)) for r in range(3)]
    for k in range(3):
        s = central.ask()
        own = [b.ask(cfg.samples) for b in robot]
        np.testing.assert_array_equal(np.concatenate(own, axis=2), s)
        w = central.tell(s, np.sum(s ** 2, axis=(1, 2)), restart=(k == 2))
        for b, piece in zip(robot, own):
            b.apply(piece, w, restart=(k == 2))
        np.testing.assert_array_equal(np.concatenate([b.theta for b in robot], axis=1),
                                      central.theta)
        np.testing.assert_array_equal(np.concatenate([b.theta_hat for b in robot], axis=1),
                                      central.theta_hat)
    assert central.restarts == 1


def test_per_robot_samples_come_from_each_robots_stream():
    from stl_pi2_ros.training.runner import sampler_rng
    cfg, groups, pi2 = _robot_blocks(T=4, R=2, seed=7)
    s = pi2.ask()
    for r, g in enumerate(groups):
        z = sampler_rng(7, r).standard_normal((cfg.samples, 4, 2))
        np.testing.assert_allclose(s[:, :, g], np.sqrt(cfg.cov_init) * z, rtol=1e-15)


def test_groups_must_partition_the_columns():
    cfg = PI2Config(samples=2)
    with pytest.raises(ValueError, match="partition"):
        PI2(np.zeros((2, 4)), cfg, [np.random.default_rng(0)] * 2, groups=[[0, 1], [1, 2]])
    with pytest.raises(ValueError, match="generators"):
        PI2(np.zeros((2, 4)), cfg, [np.random.default_rng(0)], groups=[[0, 1], [2, 3]])
    with pytest.raises(ConfigError, match="pi2.cov_structure"):
        PI2Config(cov_structure="diag")


# --- the compiled sampler and update against their references ---------------------------------

def _fma(a, b, c):
    """``a * b + c`` rounded once, exactly (rational arithmetic, then one rounding)."""
    return float(Fraction(a) * Fraction(b) + Fraction(c))


def _scatter_by_fma(samples, w, center, cov_min):
    """The scatter as the kernel sums it: over the samples in order, one rounding per term."""
    N, T, m = samples.shape
    w = np.broadcast_to(w[:, None], (N, T)) if w.ndim == 1 else w
    cov_min = np.broadcast_to(cov_min, (T, m, m))
    cov = np.empty((T, m, m))
    for t in range(T):
        for a in range(m):
            for b in range(m):
                acc = 0.0
                for i in range(N):
                    s = math.sqrt(w[i, t])
                    acc = _fma(s * (samples[i, t, a] - center[t, a]),
                               s * (samples[i, t, b] - center[t, b]), acc)
                cov[t, a, b] = cov_min[t, a, b] + acc
    return cov


@st.composite
def update_cases(draw, max_n=7, max_t=5, max_m=4):
    """Samples, weights (per trajectory or per step), centre (None or given) and floor."""
    N, T, m = (draw(st.integers(1, max_n)), draw(st.integers(1, max_t)),
               draw(st.integers(1, max_m)))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    scale = draw(st.sampled_from([1e-3, 1.0, 1e3]))
    samples = scale * rng.standard_normal((N, T, m))
    w = rng.uniform(0.0, 1.0, (N, T) if draw(st.booleans()) else (N,)) ** 4
    w /= w.sum(axis=0)
    center = scale * rng.standard_normal((T, m)) if draw(st.booleans()) else None
    B = rng.uniform(0, 1e-3, (T, m, m))
    cov_min = (draw(st.sampled_from([0.0, 1e-7, 1.0])) * np.eye(m) if draw(st.booleans())
               else B + B.transpose(0, 2, 1))
    return samples, w, center, cov_min


@settings(max_examples=60, deadline=None)
@given(update_cases())
def test_update_kernel_sums_with_one_rounding_per_term(case):
    samples, w, center, cov_min = case
    theta, cov = update(samples, w, center, cov_min)
    np.testing.assert_array_equal(theta, pi2_module.weighted_mean(samples, w))
    c = theta if center is None else center
    np.testing.assert_array_equal(cov, _scatter_by_fma(samples, w, c, cov_min))


@settings(max_examples=60, deadline=None)
@given(update_cases(max_n=120, max_t=70, max_m=6))
def test_update_equals_the_numpy_reference(case):
    """Full, per-robot (m = 2) and per-step weights; the mean is the same numpy call."""
    samples, w, center, cov_min = case
    theta, cov = update(samples, w, center, cov_min)
    theta_r, cov_r = update_reference(samples, w, center, cov_min)
    np.testing.assert_array_equal(theta, theta_r)
    assert cov.shape == cov_r.shape
    np.testing.assert_allclose(cov, cov_r, rtol=1e-12, atol=1e-12 * np.abs(cov_r).max())
    np.testing.assert_array_equal(cov, cov.transpose(0, 2, 1))


def test_update_does_not_depend_on_the_samples_layout():
    """A robot's own samples and a strided slice of a batch give the same bits."""
    rng = np.random.default_rng(4)
    batch = rng.standard_normal((20, 30, 6))
    w = rng.uniform(size=20)
    w /= w.sum()
    own = np.ascontiguousarray(batch[:, :, 2:4])
    for center in (None, rng.standard_normal((30, 2))):
        a = update(own, w, center, np.eye(2))
        b = update(batch[:, :, 2:4], w, center, np.eye(2))
        np.testing.assert_array_equal(a[1], b[1])


def _sampled_by_fma(L, z, theta_hat):
    N, T, d = z.shape
    out = np.empty((N, T, d))
    for i in range(N):
        for t in range(T):
            for a in range(d):
                acc = 0.0
                for k in range(d):
                    acc = _fma(L[t, a, k], z[i, t, k], acc)
                out[i, t, a] = theta_hat[t, a] + acc
    return out


@st.composite
def exploration_cases(draw):
    T, d, N = draw(st.integers(1, 6)), draw(st.integers(1, 6)), draw(st.integers(1, 8))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    A = rng.standard_normal((T, d, d))
    cov = 1e-3 * A @ A.transpose(0, 2, 1) + 1e-6 * np.eye(d)
    if draw(st.booleans()):                         # a singular step: the eigh factor
        cov[0] = 1e-3 * np.outer(A[0, 0], A[0, 0])
    return N, cov, rng.standard_normal((T, d)), draw(st.integers(0, 2 ** 32 - 1))


@settings(max_examples=60, deadline=None)
@given(exploration_cases())
def test_samples_are_theta_hat_plus_the_factor_times_the_normals(case):
    N, cov, theta_hat, seed = case
    T, d = theta_hat.shape
    block = Exploration(np.zeros((T, d)), PI2Config(samples=2), np.random.default_rng(seed))
    block.cov, block.theta_hat = cov, theta_hat
    s = block.ask(N)
    z = np.random.default_rng(seed).standard_normal((N, T, d))
    L, _ = pi2_module._sqrt_cov(cov)
    np.testing.assert_array_equal(s, _sampled_by_fma(L, z, theta_hat))
    np.testing.assert_allclose(s, theta_hat + np.einsum("tak,ntk->nta", L, z), rtol=1e-12,
                               atol=1e-12 * np.abs(s).max())
    assert s.flags.c_contiguous


@settings(max_examples=40, deadline=None)
@given(exploration_cases())
def test_skipping_the_zeros_above_the_diagonal_changes_no_bit(case):
    N, cov, theta_hat, seed = case
    T, d = theta_hat.shape
    L = np.linalg.cholesky(cov + 1e-6 * np.eye(d))
    z = np.random.default_rng(seed).standard_normal((N, T, d))
    z[:, :, 0] = 0.0                                     # sums that start with zeros
    out = [np.empty((N, T, d)) for _ in range(2)]
    for lower, o in zip((True, False), out):
        pi2_module._sample_kernel(L, lower, z, theta_hat, o)
    np.testing.assert_array_equal(out[0], out[1])
    np.testing.assert_array_equal(np.signbit(out[0]), np.signbit(out[1]))


def test_normals_drawn_into_a_buffer_are_those_of_the_shaped_call():
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    buf = np.empty((7, 13, 3))
    b.standard_normal(out=buf)
    np.testing.assert_array_equal(buf, a.standard_normal((7, 13, 3)))
    np.testing.assert_array_equal(a.standard_normal(5), b.standard_normal(5))


@pytest.mark.parametrize("groups", [None, [[0, 1], [2, 3], [4, 5]], [[0, 3], [1, 2, 4, 5]]])
def test_ask_writes_samples_where_asked(groups):
    cfg = PI2Config(samples=9, cov_init=1e-2)
    n = 1 if groups is None else len(groups)

    def make():
        rngs = [np.random.default_rng(20 + r) for r in range(n)]
        opt = PI2(np.zeros((8, 6)), cfg, rngs[0] if groups is None else rngs, groups=groups)
        s = opt.ask()
        opt.tell(s, np.sum((s - 0.1) ** 2, axis=(1, 2)))  # a full covariance, theta_hat != 0
        return opt

    plain, into = make(), make()
    expected = plain.ask()
    theta = np.full((10, 8, 6), np.nan)
    got = into.ask(out=theta[:9])
    assert np.shares_memory(got, theta)
    np.testing.assert_array_equal(theta[:9], expected)
    assert np.isnan(theta[9]).all()
    with pytest.raises(ShapeError, match="out"):
        into.ask(out=np.empty((9, 8, 5)))
    with pytest.raises(ShapeError, match="out"):
        into.blocks[0].ask(3, out=np.empty((9, 8, 6)))

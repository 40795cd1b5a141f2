"""The training loop: batch layout, history, determinism, evaluation."""

import numpy as np
import pytest

from stl_pi2_ros import Trainer, evaluate, train
from stl_pi2_ros.runner import batch_noise, noise_rng


def test_short_training_shapes_and_history(consensus):
    r = train(consensus, seed=0, iterations=2, samples=8)
    assert r.theta.shape == (consensus.T, consensus.m)
    assert [h["iteration"] for h in r.history] == [0, 1, 2]
    assert r.history[0]["lam"] == 0.0
    lam = consensus.pi2.with_overrides(iterations=2).lam_values()
    assert [h["lam"] for h in r.history[1:]] == pytest.approx(list(lam))
    for h in r.history:
        assert {"cost", "robustness", "subtask_robustness", "wall_s"} <= set(h)
        assert len(h["subtask_robustness"]) == 7
    for h in r.history[1:]:
        assert {"J_mean", "J_min", "C_mean", "rho_mean", "ess", "satisfied_frac"} <= set(h)
    # iteration 0 is the base law alone
    x, u = consensus.rollout()
    assert r.history[0]["robustness"] == pytest.approx(float(consensus.task.robustness(x)[0]), abs=0)
    # the final trajectory is the rollout of the final theta
    xf, uf = consensus.rollout(r.theta)
    np.testing.assert_array_equal(r.trajectory[0], xf[0])
    assert r.final["cost"] == pytest.approx(float(consensus.cost(xf, uf)[0]), abs=0)
    assert r.final["robustness"] == r.history[-1]["robustness"]


def test_seeded_determinism(navigation_noisy):
    a = train(navigation_noisy, seed=3, iterations=3, samples=10)
    b = train(navigation_noisy, seed=3, iterations=3, samples=10)
    c = train(navigation_noisy, seed=4, iterations=3, samples=10)
    np.testing.assert_array_equal(a.theta, b.theta)
    strip = lambda hist: [{k: v for k, v in h.items() if k != "wall_s"} for h in hist]
    assert strip(a.history) == strip(b.history)
    assert not np.array_equal(a.theta, c.theta)


def test_batch_layout_and_noise(navigation_noisy):
    tr = Trainer(navigation_noisy, seed=1, iterations=2, samples=6)
    b = tr.ask()
    assert b.index == 1 and b.size == 7 and b.n_samples == 6
    np.testing.assert_array_equal(b.theta[-1], 0.0)             # the mean row is theta^(0)
    np.testing.assert_array_equal(b.kff, np.cumsum(b.theta, axis=1))
    w = batch_noise(navigation_noisy, 1, b)
    assert w.shape == (7, navigation_noisy.T, 2)
    np.testing.assert_array_equal(w[-1], 0.0)                   # the mean row is noise-free
    for row in range(6):                                        # each row its own stream
        np.testing.assert_array_equal(w[row], navigation_noisy.noise(1, noise_rng(1, 1, row))[0])
    with pytest.raises(ValueError, match="expected batch 1"):
        tr.tell(type(b)(2, b.theta, 6, b.lam), *navigation_noisy.rollout(b.theta))


@pytest.mark.parametrize("cov_structure", ["full", "per_robot"])
def test_batch_samples_written_into_the_batch(consensus, cov_structure):
    """Batch 2 (a moved mean and Nesterov point): the samples are those of PI2.ask, the last
    row the mean, and kff (built on demand) is np.cumsum of theta bit for bit."""
    tr = Trainer(consensus, seed=3, iterations=2, samples=5, cov_structure=cov_structure)
    twin = Trainer(consensus, seed=3, iterations=2, samples=5, cov_structure=cov_structure)
    for t in (tr, twin):
        b = t.ask()
        t.tell(b, *consensus.rollout(b.theta))
    b = tr.ask()
    assert np.any(b.theta[-1] != 0.0)
    np.testing.assert_array_equal(b.theta[:5], twin.pi2.ask())
    np.testing.assert_array_equal(b.theta[-1], tr.pi2.theta)
    np.testing.assert_array_equal(b.kff, np.cumsum(b.theta, axis=1))


def test_lin_and_none_base_laws_train(navigation):
    for law in ("lin", "none"):
        r = train(navigation, base_law=law, seed=0, iterations=2, samples=8)
        assert r.base_law == law
        assert np.isfinite(r.final["cost"])


def test_evaluate_reports_spread(navigation_noisy):
    res = evaluate(navigation_noisy, np.zeros((navigation_noisy.T, 2)), runs=12, seed=0)
    assert res["runs"] == 12 and len(res["cost"]) == 12
    assert res["robustness_std"] > 0
    assert res["robustness_mean"] == pytest.approx(np.mean(res["robustness"]))
    assert "x" not in res
    # the same runs with their states: each run's robustness and cost follow from its x
    tr = evaluate(navigation_noisy, np.zeros((navigation_noisy.T, 2)), runs=12, seed=0,
                  trajectories=True)
    assert tr["x"].shape == (12, navigation_noisy.T + 1, 2)
    assert tr["robustness"] == res["robustness"] and tr["cost"] == res["cost"]
    np.testing.assert_array_equal(navigation_noisy.task.robustness(tr["x"]), res["robustness"])


def test_nesterov_restart_rule(consensus):
    from stl_pi2_ros.pi2 import penalty
    r = train(consensus, seed=0, iterations=8, samples=10, nesterov=True, nesterov_restart=True)
    H = r.history
    J = lambda h, lam: h["cost"] + float(penalty(h["robustness"], consensus.rho_min, lam))
    assert H[1]["restart"] is False
    flags = []
    for k in range(2, len(H)):
        expected = J(H[k - 1], H[k]["lam"]) > J(H[k - 2], H[k]["lam"])
        assert H[k]["restart"] == expected
        flags.append(expected)
    assert any(flags)                   # seed 0 restarts (iterations 5 and 6)
    off = train(consensus, seed=0, iterations=8, samples=10, nesterov=True, nesterov_restart=False)
    assert not any(h.get("restart") for h in off.history)
    assert not np.array_equal(off.theta, r.theta)       # a restart changes the path


def test_time_to_reach_of_a_nan_trace_is_nan():
    from stl_pi2_ros.costs import time_to_reach
    rho = np.array([[[-1.0], [0.1], [0.2]], [[-1.0], [np.nan], [0.2]]])
    c = time_to_reach(None, None, rho_psi=rho, dt=0.5, rho_min=0.05)
    assert c[0] == 0.5 and np.isnan(c[1])


def test_per_robot_covariance_trains_from_each_robots_stream(consensus):
    """cov_structure: per_robot gives a block-diagonal covariance and the robots' own samples."""
    from stl_pi2_ros.runner import robot_columns, run, sampler_rng
    s = consensus
    tr = Trainer(s, seed=3, iterations=2, samples=4, cov_structure="per_robot")
    batch = tr.ask()
    assert robot_columns(s) == [[0, 1], [2, 3], [4, 5]]
    z = sampler_rng(3, 1).standard_normal((4, s.T, 2))
    np.testing.assert_allclose(batch.theta[:4, :, 2:4], np.sqrt(tr.config.cov_init) * z,
                               rtol=1e-15)
    r = run(tr)
    cov = tr.pi2.cov
    assert cov.shape == (s.T, 6, 6) and np.all(cov[:, 0, 2:] == 0) and np.all(cov[:, 2:4, 4:] == 0)
    full = train(s, seed=3, iterations=2, samples=4)
    assert not np.array_equal(r.theta, full.theta)

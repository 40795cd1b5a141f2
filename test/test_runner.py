"""The training loop: batch layout, history, determinism, evaluation."""

import numpy as np
import pytest

from stl_pi2_ros import Trainer, evaluate, train
from stl_pi2_ros.core.control_laws import LAW_PPC
from stl_pi2_ros.errors import ShapeError
from stl_pi2_ros.training.runner import batch_noise, noise_rng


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
    assert r.history[0]["robustness"] == pytest.approx(
        float(consensus.task.robustness(x)[0]), abs=0)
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

    def strip(hist):
        return [{k: v for k, v in h.items() if k != "wall_s"} for h in hist]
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
    row the mean, and kff (built on demand) is np.cumsum of theta bit for bit.
    """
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
    from stl_pi2_ros.core.pi2 import penalty
    r = train(consensus, seed=0, iterations=8, samples=10, nesterov=True, nesterov_restart=True)
    H = r.history

    def J(h, lam):
        return h["cost"] + float(penalty(h["robustness"], consensus.rho_min, lam))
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
    from stl_pi2_ros.core.costs import time_to_reach
    rho = np.array([[[-1.0], [0.1], [0.2]], [[-1.0], [np.nan], [0.2]]])
    c = time_to_reach(None, None, rho_psi=rho, dt=0.5, rho_min=0.05)
    assert c[0] == 0.5 and np.isnan(c[1])


def test_per_robot_covariance_trains_from_each_robots_stream(consensus):
    """cov_structure: per_robot gives a block-diagonal covariance and the robots' own samples."""
    from stl_pi2_ros.training.runner import robot_columns, run, sampler_rng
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


def test_rollout_into_given_buffers_equals_a_fresh_rollout(consensus):
    rng = np.random.default_rng(4)
    theta = rng.normal(scale=0.01, size=(3, consensus.T, consensus.m))
    x0, u0 = consensus.model.rollout(theta, None, LAW_PPC, cumulative=True)
    out = (np.full(x0.shape, np.nan), np.full(u0.shape, np.nan))
    x1, u1 = consensus.model.rollout(theta, None, LAW_PPC, cumulative=True, out=out)
    assert x1 is out[0] and u1 is out[1]
    np.testing.assert_array_equal(x1, x0)
    np.testing.assert_array_equal(u1, u0)
    with pytest.raises(ShapeError, match="out arrays"):
        consensus.model.rollout(theta, None, LAW_PPC, out=(out[0][:2], out[1][:2]))
    with pytest.raises(ShapeError, match="out arrays"):
        consensus.model.rollout(theta, None, LAW_PPC, out=(out[0].astype(np.float32), out[1]))


def test_the_buffer_ring_keeps_what_the_trainer_looks_back_at(navigation):
    """run() reuses three buffer pairs: the entry's samples recorded with batch k (those of
    batch k - 1) are intact in the callback, and the result equals a loop with fresh arrays.
    """
    seen, copies = [], []

    def callback(trainer, batch, x, u, entry):
        seen.append(x)
        copies.append(x.copy())
        if trainer.entry_samples is not None:
            np.testing.assert_array_equal(trainer.entry_samples[0], copies[-2][:-1])

    r = train(navigation, seed=3, iterations=5, samples=6, callback=callback)
    assert seen[0] is seen[3] and seen[1] is seen[4] and len({id(x) for x in seen[:3]}) == 3
    fresh = Trainer(navigation, seed=3, iterations=5, samples=6)
    while not fresh.done:
        b = fresh.ask()
        fresh.tell(b, *navigation.model.rollout(np.cumsum(b.theta, axis=1),
                                                batch_noise(navigation, 3, b), fresh.law.code,
                                                fresh.law.gain))
    np.testing.assert_array_equal(r.theta, fresh.result().theta)
    assert r.final == fresh.result().final

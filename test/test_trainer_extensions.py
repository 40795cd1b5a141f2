"""The ideas beyond the paper inside the training loop; the defaults leave training unchanged."""

import numpy as np
import pytest

from stl_pi2_ros import Trainer, train
from stl_pi2_ros.core.adapt import dual_lam
from stl_pi2_ros.core.costtogo import step_objective
from stl_pi2_ros.core.pi2 import weights

from stl_pi2_ros.core.pi2 import penalty
from stl_pi2_ros.training.runner import Batch, batch_noise, make_pi2, single_threaded_blas

# Short runs of each scenario (seed 1). The bits of a training depend on the machine (OpenBLAS
# and numpy pick kernels by CPU), so the reference is computed here, not recorded: Algorithm 1
# written plainly with the package's pieces (sampler, rollout, robustness, cost, weights,
# update), none of the ideas beyond the paper.
RUNS = {
    "consensus": {"iterations": 3, "samples": 8},
    "navigation": {"iterations": 3, "samples": 10},
    "navigation_noisy": {"iterations": 3, "samples": 10, "cov_structure": "per_robot"},
}


def plain_training(s, seed, **kw):
    """``(cost, robustness, theta)`` of the final mean, by the plain loop of Algorithm 1."""
    config = s.pi2.with_overrides(**kw)
    pi2 = make_pi2(s, config, seed)
    law = s.base_law
    with single_threaded_blas():
        for k in range(1, config.iterations + 2):
            N = config.samples if k <= config.iterations else 0
            lam = pi2.lam if N else 0.0
            mean = pi2.theta[None]
            theta = np.concatenate([pi2.ask(), mean]) if N else mean.copy()
            batch = Batch(index=k, theta=theta, n_samples=N, lam=lam)
            x, u = s.model.rollout(np.cumsum(theta, axis=1), batch_noise(s, seed, batch),
                                   law.code, law.gain)
            C, rho = s.cost(x, u), s.task.robustness(x)
            if N:
                pi2.tell(theta[:N], C[:N] + penalty(rho[:N], s.rho_min, lam))
    return float(C[-1]), float(rho[-1]), pi2.theta


@pytest.mark.parametrize("name", sorted(RUNS))
def test_the_defaults_leave_training_unchanged(name, request):
    s = request.getfixturevalue(name)
    kw = RUNS[name]
    cost, rho, theta = plain_training(s, 1, **kw)
    # settings of switched-off ideas must not matter either
    for extra in ({}, {"ess_target": 0.7, "lam_step": 3.0, "funnel_step": 0.5, "lam_max": 1e3}):
        r = train(s, seed=1, **kw, **extra)
        assert (r.final["cost"], r.final["robustness"]) == (cost, rho)
        np.testing.assert_array_equal(r.theta, theta)
        assert not {"h", "funnel_shift"} & set(r.history[-1])


def test_per_step_weighting_uses_the_step_objectives(navigation):
    """One iteration by hand: per-step weights from J_t, then theta_t = sum_i w_it samples_it."""
    tr = Trainer(navigation, seed=2, iterations=1, samples=12, weighting="per_step",
                 nesterov=False)
    b = tr.ask()
    x, u = navigation.rollout(b.theta)
    tr.tell(b, x, u)
    J = step_objective(navigation, x[:12], u[:12], b.lam)
    theta = np.empty_like(tr.pi2.theta)
    for t in range(navigation.T):
        w = weights(J[:, t], h=10.0, elite=navigation.pi2.elite)
        theta[t] = w @ b.theta[:12, t]
    np.testing.assert_allclose(tr.pi2.theta, theta, rtol=1e-10, atol=1e-15)


def test_dual_lam_in_the_loop_follows_its_formula(navigation):
    c = dict(iterations=6, samples=10, lam_schedule="dual", lam_start=5.0, lam_step=0.7,
             lam_margin=0.004)
    r = train(navigation, seed=0, **c)
    h = r.history
    assert h[1]["lam"] == 5.0
    for k in range(1, 6):
        expected = dual_lam(h[k]["lam"], h[k - 1]["robustness"], navigation.rho_min, step=0.7,
                            lam_min=r.pi2_config.lam_min, lam_max=r.pi2_config.lam_max,
                            margin=0.004)
        assert h[k + 1]["lam"] == pytest.approx(expected, rel=1e-14)


def test_funnel_shift_in_the_loop_follows_the_mean(navigation):
    r = train(navigation, seed=0, iterations=5, samples=10, funnel_adapt="shift",
              funnel_step=0.1, funnel_max=0.3)
    h = r.history
    shift = np.zeros(2)
    for k in range(1, 6):
        met = np.array(h[k - 1]["subtask_robustness"]) >= navigation.rho_min
        shift = np.clip(shift + np.where(met, 0.1, -0.1), 0.0, 0.3)
        np.testing.assert_allclose(h[k]["funnel_shift"], shift, rtol=1e-14)
    # the result carries the funnel its theta was learned with
    f0 = navigation.subtasks[0].funnel
    d = shift[0] * (f0.rho_max - f0.gamma_inf)
    assert r.scenario.subtasks[0].funnel.rho_max == pytest.approx(f0.rho_max - d, rel=1e-14)
    x, _ = r.scenario.rollout(r.theta)
    np.testing.assert_array_equal(x[0], r.trajectory[0])


def test_ess_temperature_in_the_loop_holds_the_target(navigation):
    r = train(navigation, seed=0, iterations=3, samples=20, temperature="ess", ess_target=0.25)
    for e in r.history[1:]:
        assert e["ess"] == pytest.approx(5.0, rel=1e-4) or e["h"] in (0.0, 1e4)
        assert e["h"] >= 0.0

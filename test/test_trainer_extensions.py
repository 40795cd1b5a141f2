"""The ideas beyond the paper inside the training loop; the defaults leave training unchanged."""

import numpy as np
import pytest

from stl_pi2_ros import Trainer, train
from stl_pi2_ros.adapt import dual_lam
from stl_pi2_ros.costtogo import step_objective
from stl_pi2_ros.pi2 import weights

# Recorded with the code before the extensions (commit 5db28d9): seed 1, a short run. An
# intended change of the arithmetic elsewhere (e.g. a faster update) may move these last bits;
# then re-record them, and check that the change was meant to do so. navigation_noisy was
# re-recorded when every rollout got its own noise stream (issue 7: the result must not depend
# on how the rows are split across simulators), which changes every noisy draw.
BEFORE = {
    "consensus": ({"iterations": 3, "samples": 8},
                  "0x1.20705e2f7a936p+3", "-0x1.a0b70693f821bp-1", "0x1.286fc069558b7p+0"),
    "navigation": ({"iterations": 3, "samples": 10},
                   "0x1.3333333333334p+2", "0x1.bc3567a1b6ac0p-5", "0x1.237c7301f048ep+0"),
    "navigation_noisy": ({"iterations": 3, "samples": 10, "cov_structure": "per_robot"},
                         "0x1.399999999999ap+2", "-0x1.35f9f8bc7eb58p-3", "0x1.d6d74edc74a03p-1"),
}


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_the_defaults_leave_training_unchanged(name, request):
    s = request.getfixturevalue(name)
    kw, cost, rho, theta_sq = BEFORE[name]
    # settings of switched-off ideas must not matter either
    for extra in ({}, {"ess_target": 0.7, "lam_step": 3.0, "funnel_step": 0.5, "lam_max": 1e3}):
        r = train(s, seed=1, **kw, **extra)
        assert (r.final["cost"].hex(), r.final["robustness"].hex(),
                float(np.sum(r.theta ** 2)).hex()) == (cost, rho, theta_sq)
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

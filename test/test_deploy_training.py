"""Training for the deployment: train_under, the chance constraint of risk.draws, their draws."""

import dataclasses
import json

import numpy as np
import pytest

from stl_pi2_ros import ConfigError, Trainer, load_scenario, train
from stl_pi2_ros.core.pi2 import PI2Config, penalty, risk_scores
from stl_pi2_ros.core.streams import fixed_noise_rng, fixed_offset_rng, noise_rng, offset_rng
from stl_pi2_ros.scenario import yaml12
from stl_pi2_ros.scenario.loader import Scenario
from stl_pi2_ros.training.runner import Scores, rows_draws, rows_noise


def test_risk_scores_against_a_hand_computation():
    # two samples, four draws each; q = 0.25: the order statistics at (4 - 1) 0.25 = 0.75
    C = np.array([1.0, 2.0, 3.0, 6.0, 0.5, 0.5, 0.5, 0.5])
    rho = np.array([0.03, -0.01, 0.05, 0.02, 0.10, 0.20, 0.40, 0.30])
    Cm, q = risk_scores(C, rho, 4, 0.25)
    np.testing.assert_allclose(Cm, [3.0, 0.5])
    # sample 0 sorted: -0.01, 0.02, 0.03, 0.05 -> -0.01 + 0.75 (0.02 + 0.01) = 0.0125
    # sample 1 sorted: 0.10, 0.20, 0.30, 0.40 -> 0.10 + 0.75 0.10 = 0.175
    np.testing.assert_allclose(q, [0.0125, 0.175], rtol=1e-12)
    # q = 0: the worst draw; one draw: the rollout's own values (same objects, same bits)
    np.testing.assert_array_equal(risk_scores(C, rho, 4, 0.0)[1], [-0.01, 0.10])
    Cs, rs = risk_scores(C, rho, 1, 0.05)
    assert Cs is C and rs is rho


def test_trainer_objective_uses_the_quantile(consensus_deploy):
    tr = Trainer(consensus_deploy, seed=0, samples=2, iterations=1, risk_draws=4,
                 risk_quantile=0.25)
    batch = tr.ask()
    assert batch.size == 2 * 4 + 4 and batch.n_samples == 8 and batch.draws == 4
    # each sample's rows repeat it; the mean's rows are the mean
    np.testing.assert_array_equal(batch.theta[0], batch.theta[3])
    assert np.any(batch.theta[3] != batch.theta[4])
    np.testing.assert_array_equal(batch.theta[8:], 0.0)
    C = np.array([1.0, 2.0, 3.0, 6.0, 0.5, 0.5, 0.5, 0.5, 9, 9, 9, 9])
    rho = np.array([0.03, -0.01, 0.05, 0.02, 0.10, 0.20, 0.40, 0.30, 0, 0, 0, 0])
    sc = Scores(C=C, rho=rho, sub=np.zeros((12, 7)), rho_psi=None)
    J = tr.objective(batch, sc)
    lam, rmin = batch.lam, consensus_deploy.rho_min
    np.testing.assert_allclose(J, [3.0 + lam * (rmin - 0.0125) ** 3, 0.5], rtol=1e-12)
    assert penalty(0.175, rmin, lam) == 0


@pytest.fixture(scope="module")
def consensus_deploy(config_dir):
    # trained under its conditions (the shipped file trains nominally: docs/robustness.md)
    s = load_scenario(config_dir / "consensus_deploy.yaml")
    return dataclasses.replace(s, pi2=s.pi2.with_overrides(train_under="deployment"))


@pytest.fixture(scope="module")
def nav_deploy(config_dir):
    return load_scenario(config_dir / "navigation_deploy.yaml")


def test_settings_are_validated_on_one_line(config_dir):
    for kw, msg in (({"train_under": "robust"}, "pi2.train_under = 'robust': expected 'nominal' "
                     "or 'deployment'"),
                    ({"risk_draws": 0}, "pi2.risk.draws = 0: expected an integer >= 1"),
                    ({"risk_draws": 2.5}, "pi2.risk.draws = 2.5"),
                    ({"risk_quantile": 1.5}, "pi2.risk.quantile = 1.5: expected a probability"),
                    ({"risk_quantile": True}, "pi2.risk.quantile = True"),
                    ({"risk_draws": 3, "weighting": "per_step"}, "needs pi2.weighting")):
        with pytest.raises(ConfigError, match=msg.replace("(", r"\(").replace(")", r"\)")) as e:
            PI2Config(**kw)
        assert "\n" not in str(e.value)
    d = yaml12.load_file(config_dir / "consensus.yaml")
    d["pi2"]["risk"] = {"draws": 2, "quantile": 0.1, "level": 3}
    with pytest.raises(ConfigError, match=r"pi2.risk: unknown key\(s\) \['level'\]"):
        Scenario.from_dict(d)
    d["pi2"]["risk"] = {"draws": 2, "quantile": 0.1}
    d["pi2"]["train_under"] = "deployment"
    s = Scenario.from_dict(d)
    assert (s.pi2.risk_draws, s.pi2.risk_quantile, s.pi2.train_under) == (2, 0.1, "deployment")
    # deployment training needs the section
    with pytest.raises(ConfigError, match="needs a deployment: section"):
        Trainer(s)
    with pytest.raises(ConfigError, match="learning = 'central'"):
        Trainer(load_scenario(config_dir / "consensus.yaml"), learning="robots", risk_draws=2)


def test_defaults_are_nominal(consensus):
    c = consensus.pi2
    assert (c.train_under, c.risk_draws) == ("nominal", 1)
    tr = Trainer(consensus, iterations=1, samples=3)
    b = tr.ask()
    assert b.size == 4 and b.draws == 1 and tr.latency == 0 and tr.conditions is None
    x0, w = tr.draws_of(b)
    assert x0 is None and w is None


def test_row_draws_follow_their_streams(nav_deploy):
    s = nav_deploy
    c = s.deployment
    x0, w = rows_draws(s, c, 3, 5, 4, 2, 6)             # rows 2, 3 (samples), 4, 5 (mean 0, 1)
    for row, k in ((2, 0), (3, 1)):
        np.testing.assert_array_equal(x0[k], s.x0 + c.offsets(offset_rng(3, 5, row), 1, 1)[0])
        np.testing.assert_array_equal(w[k], c.noise(noise_rng(3, 5, row), 1, s.T, 1)[0])
    for row, j in ((4, 0), (5, 1)):
        np.testing.assert_array_equal(
            x0[row - 2], s.x0 + c.offsets(fixed_offset_rng(3, j), 1, 1)[0])
        np.testing.assert_array_equal(w[row - 2], c.noise(fixed_noise_rng(3, j), 1, s.T, 1)[0])
    # the mean's draws are the same in every batch; any split gives the same rows
    x0b, wb = rows_draws(s, c, 3, 9, 4, 4, 6)
    np.testing.assert_array_equal(x0b, x0[2:])
    a = rows_draws(s, c, 3, 5, 4, 0, 6)
    np.testing.assert_array_equal(a[1][2:], w)
    # nominal: the process noise of rows_noise
    assert rows_draws(s, None, 3, 5, 4, 0, 6)[0] is None


def test_deployment_training_is_seeded_and_scores_the_mean_on_fixed_draws(nav_deploy):
    kw = dict(seed=1, iterations=2, samples=6, risk_draws=3, risk_quantile=0.2)
    a = train(nav_deploy, **kw)
    b = train(nav_deploy, **kw)
    np.testing.assert_array_equal(a.theta, b.theta)
    for h, g in zip(a.history, b.history):
        assert {k: v for k, v in h.items() if k != "wall_s"} == \
            {k: v for k, v in g.items() if k != "wall_s"}
    # the history's mean entry is the quantile over the fixed draws of the mean policy
    tr = Trainer(nav_deploy, **kw)
    from stl_pi2_ros.training.runner import run
    res = run(tr)
    s = nav_deploy
    Dm = 3
    c = s.deployment
    x0 = np.stack([s.x0 + c.offsets(fixed_offset_rng(1, j), 1, 1)[0] for j in range(Dm)])
    w = np.stack([c.noise(fixed_noise_rng(1, j), 1, s.T, 1)[0] for j in range(Dm)])
    x, u = s.model.rollout(np.broadcast_to(res.theta, (Dm,) + res.theta.shape), w,
                           s.base_law.code, cumulative=True, x0=x0,
                           latency=c.latency_steps(s.dt))
    rho = s.task.robustness(x)
    assert res.final["robustness"] == pytest.approx(float(np.quantile(rho, 0.2)), abs=1e-12)
    assert res.final["cost"] == pytest.approx(float(s.cost(x, u).mean()), abs=1e-12)
    np.testing.assert_array_equal(res.trajectory[0], x[0])


def test_latency_reaches_the_training_rollouts(consensus_deploy):
    tr = Trainer(consensus_deploy, seed=0, iterations=1, samples=2, risk_draws=1)
    assert tr.latency == 5 and tr.conditions == consensus_deploy.deployment
    b = tr.ask()
    x0, w = tr.draws_of(b)
    assert x0.shape == (3, 6) and w.shape == (3, 1000, 6)
    assert np.all(np.hypot(*(x0 - consensus_deploy.x0).reshape(3, 3, 2).transpose(2, 0, 1))
                  <= 0.02)
